//! Image files: 8-bit colour/gray images, 16-bit depth PNGs, KITTI flow
//! PNGs, and bilinear resizing.
//!
//! Every reader names the file in its error; truncated or corrupt files are
//! decoder errors, never panics.

use std::path::Path;

use anyhow::{bail, Context, Result};
use image::{DynamicImage, ImageBuffer, Luma, Rgb};

/// A row-major image with interleaved channels.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<T>,
}

impl<T: Copy> Image<T> {
    pub fn at(&self, x: usize, y: usize, c: usize) -> T {
        self.data[(y * self.width + x) * self.channels + c]
    }
}

/// Optical flow in pixels with a validity mask (KITTI flow PNG).
#[derive(Clone, Debug)]
pub struct FlowField {
    pub width: usize,
    pub height: usize,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    pub valid: Vec<bool>,
}

fn decode(path: &Path) -> Result<DynamicImage> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot open image {}", path.display()))?;
    // JPEG decoders fill a cut-off scan with grey and report success; a
    // frame that lost its end is a fault, not an image. (Every JPEG of the
    // real datasets ends with its EOI marker within its last bytes.)
    if image::guess_format(&bytes).ok() == Some(image::ImageFormat::Jpeg) {
        let tail = &bytes[bytes.len().saturating_sub(64)..];
        if !tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
            bail!("cannot decode image {} (truncated or corrupt?): JPEG without its end-of-image marker", path.display());
        }
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    if reader.format().is_none() {
        // Not recognisable by content: let the extension's decoder say why.
        if let Ok(f) = image::ImageFormat::from_path(path) {
            reader.set_format(f);
        }
    }
    reader.decode().with_context(|| {
        format!(
            "cannot decode image {} (truncated or corrupt?)",
            path.display()
        )
    })
}

/// Reads any 8- or 16-bit image as RGB, 8 bits per channel.
pub fn read_rgb8(path: &Path) -> Result<Image<u8>> {
    let img = decode(path)?.into_rgb8();
    let (w, h) = img.dimensions();
    Ok(Image {
        width: w as usize,
        height: h as usize,
        channels: 3,
        data: img.into_raw(),
    })
}

/// Reads any image as 8-bit luminance (ITU-R 601 weights, as `image` does).
pub fn read_gray8(path: &Path) -> Result<Image<u8>> {
    let img = decode(path)?.into_luma8();
    let (w, h) = img.dimensions();
    Ok(Image {
        width: w as usize,
        height: h as usize,
        channels: 1,
        data: img.into_raw(),
    })
}

/// Reads a single-channel 16-bit PNG (depth maps). Anything else is an
/// error: silently converting an 8-bit image would give wrong depths.
pub fn read_u16(path: &Path) -> Result<Image<u16>> {
    match decode(path)? {
        DynamicImage::ImageLuma16(img) => {
            let (w, h) = img.dimensions();
            Ok(Image {
                width: w as usize,
                height: h as usize,
                channels: 1,
                data: img.into_raw(),
            })
        }
        other => bail!(
            "{}: expected a 16-bit single-channel PNG, found {:?}",
            path.display(),
            other.color()
        ),
    }
}

/// Reads a KITTI flow PNG: 16-bit RGB, u = (R - 2^15) / 64,
/// v = (G - 2^15) / 64, B > 0 marks valid pixels.
pub fn read_flow_png(path: &Path) -> Result<FlowField> {
    let img = match decode(path)? {
        DynamicImage::ImageRgb16(img) => img,
        other => bail!(
            "{}: expected a 16-bit RGB KITTI flow PNG, found {:?}",
            path.display(),
            other.color()
        ),
    };
    let (w, h) = img.dimensions();
    let n = (w * h) as usize;
    let raw = img.into_raw();
    let mut f = FlowField {
        width: w as usize,
        height: h as usize,
        u: vec![0.0; n],
        v: vec![0.0; n],
        valid: vec![false; n],
    };
    for i in 0..n {
        f.u[i] = (raw[3 * i] as f32 - 32768.0) / 64.0;
        f.v[i] = (raw[3 * i + 1] as f32 - 32768.0) / 64.0;
        f.valid[i] = raw[3 * i + 2] > 0;
    }
    Ok(f)
}

/// Writes a KITTI flow PNG (values clamped to the representable range).
pub fn write_flow_png(path: &Path, f: &FlowField) -> Result<()> {
    let mut raw = Vec::with_capacity(f.u.len() * 3);
    for i in 0..f.u.len() {
        let enc = |x: f32| (x * 64.0 + 32768.0).round().clamp(0.0, 65535.0) as u16;
        raw.extend_from_slice(&[enc(f.u[i]), enc(f.v[i]), f.valid[i] as u16]);
    }
    let img: ImageBuffer<Rgb<u16>, Vec<u16>> =
        ImageBuffer::from_raw(f.width as u32, f.height as u32, raw)
            .context("flow field size does not match its data")?;
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Writes a 16-bit gray PNG.
pub fn write_u16(path: &Path, img: &Image<u16>) -> Result<()> {
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(img.width as u32, img.height as u32, img.data.clone())
            .context("image size does not match its data")?;
    buf.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Writes an 8-bit RGB PNG.
pub fn write_rgb8(path: &Path, img: &Image<u8>) -> Result<()> {
    if img.channels != 3 {
        bail!("write_rgb8 needs 3 channels, got {}", img.channels);
    }
    let buf: ImageBuffer<Rgb<u8>, Vec<u8>> =
        ImageBuffer::from_raw(img.width as u32, img.height as u32, img.data.clone())
            .context("image size does not match its data")?;
    buf.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// 8-bit to f32 in [0, 1].
pub fn to_f32(img: &Image<u8>) -> Image<f32> {
    Image {
        width: img.width,
        height: img.height,
        channels: img.channels,
        data: img.data.iter().map(|&v| v as f32 / 255.0).collect(),
    }
}

/// Bilinear resize with pixel centres aligned (`x_src + 0.5 = (x_dst + 0.5)
/// * w_src / w_dst`, PyTorch's `align_corners = false` without
/// antialiasing), edges clamped. Intrinsics scale with the same map
/// (see `datasets::Intrinsics::resized`).
pub fn resize_bilinear(img: &Image<f32>, width: usize, height: usize) -> Image<f32> {
    if img.width == 0 || img.height == 0 || width == 0 || height == 0 {
        return Image {
            width,
            height,
            channels: img.channels,
            data: vec![0.0; width * height * img.channels],
        };
    }
    let (sw, sh) = (
        img.width as f32 / width as f32,
        img.height as f32 / height as f32,
    );
    let ch = img.channels;
    let mut out = vec![0.0f32; width * height * ch];
    for y in 0..height {
        let fy = ((y as f32 + 0.5) * sh - 0.5).max(0.0);
        let y0 = (fy as usize).min(img.height - 1);
        let y1 = (y0 + 1).min(img.height - 1);
        let wy = fy - y0 as f32;
        for x in 0..width {
            let fx = ((x as f32 + 0.5) * sw - 0.5).max(0.0);
            let x0 = (fx as usize).min(img.width - 1);
            let x1 = (x0 + 1).min(img.width - 1);
            let wx = fx - x0 as f32;
            for c in 0..ch {
                let a = img.at(x0, y0, c) * (1.0 - wx) + img.at(x1, y0, c) * wx;
                let b = img.at(x0, y1, c) * (1.0 - wx) + img.at(x1, y1, c) * wx;
                out[(y * width + x) * ch + c] = a * (1.0 - wy) + b * wy;
            }
        }
    }
    Image {
        width,
        height,
        channels: ch,
        data: out,
    }
}

/// Reads a `.npy` file holding a 2-D little-endian float32 array
/// (C order), as written by `numpy.save(path, a.astype(np.float32))`.
/// Returns (height, width, values).
pub fn read_npy_f32(path: &Path) -> Result<(usize, usize, Vec<f32>)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("{}: not a .npy file", path.display());
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!("{}: unsupported .npy version {}", path.display(), v),
    };
    let header = bytes
        .get(start..start + hlen)
        .map(|h| String::from_utf8_lossy(h).into_owned())
        .with_context(|| format!("{}: truncated .npy header", path.display()))?;
    if !header.contains("'descr': '<f4'") || header.contains("'fortran_order': True") {
        bail!(
            "{}: expected a C-order little-endian float32 array, header {}",
            path.display(),
            header.trim()
        );
    }
    let shape_str = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .with_context(|| format!("{}: no shape in .npy header", path.display()))?;
    let dims: Vec<usize> = shape_str
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("{}: bad shape `{}`", path.display(), shape_str))?;
    let (h, w) = match dims.as_slice() {
        [h, w] => (*h, *w),
        [1, h, w] | [h, w, 1] => (*h, *w),
        _ => bail!(
            "{}: expected a 2-D array, shape ({})",
            path.display(),
            shape_str
        ),
    };
    let data = &bytes[start + hlen..];
    let Some(expected) = h.checked_mul(w).and_then(|n| n.checked_mul(4)) else {
        bail!("{}: shape {}x{} is too large", path.display(), h, w);
    };
    if data.len() != expected {
        bail!(
            "{}: {} data bytes for shape {}x{} (truncated?)",
            path.display(),
            data.len(),
            h,
            w
        );
    }
    let vals = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok((h, w, vals))
}

/// Writes a 2-D little-endian float32 `.npy` (version 1.0, C order), the
/// format [`read_npy_f32`] and `numpy.load` read, so depth maps a run
/// dumps open in any numpy session without a converter.
pub fn write_npy_f32(path: &Path, height: usize, width: usize, data: &[f32]) -> Result<()> {
    write_npy_f32_nd(path, &[height, width], data)
}

/// [`write_npy_f32`] for any shape (e.g. planar images `[3, H, W]`).
pub fn write_npy_f32_nd(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    if shape.is_empty() || data.len() != shape.iter().product::<usize>() {
        bail!("{}: {} values for the shape {:?}", path.display(), data.len(), shape);
    }
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 { format!("{},", dims[0]) } else { dims.join(", ") };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({tuple}), }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + 4 * data.len());
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// Reads a float32 `.npy` of the given shape exactly (the files a run or
/// `ovo pretrain --export-targets` writes).
pub fn read_npy_f32_shape(path: &Path, shape: &[usize]) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" || bytes[6] != 1 {
        bail!("{}: not a version 1 .npy file", path.display());
    }
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = bytes.get(10..10 + hlen).map(|h| String::from_utf8_lossy(h).into_owned()).with_context(|| format!("{}: truncated .npy header", path.display()))?;
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 { format!("{},", dims[0]) } else { dims.join(", ") };
    if !header.contains("'descr': '<f4'") || header.contains("'fortran_order': True") || !header.replace(' ', "").contains(&format!("'shape':({})", tuple.replace(' ', ""))) {
        bail!("{}: expected a C-order float32 array of shape ({tuple}), header {}", path.display(), header.trim());
    }
    let data = &bytes[10 + hlen..];
    let n: usize = shape.iter().product();
    if data.len() != 4 * n {
        bail!("{}: {} data bytes for shape ({tuple}) (truncated?)", path.display(), data.len());
    }
    Ok(data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}
