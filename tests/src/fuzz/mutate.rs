//! The mutations of `ovo-fuzz`: byte-level (AFL's havoc stages: bit
//! flips, interesting values, arithmetic, chunk deletion, insertion,
//! duplication and overwrite, truncation, splicing), token-level for text
//! formats (numbers replaced by NaN, inf, -0, 1e308, huge integers; lines
//! dropped, duplicated, swapped; fields added and removed; separators
//! inserted), chunk-aware for PNG (the CRC is recomputed, so a mutation
//! reaches the decoder instead of failing the checksum) and header-aware
//! for safetensors (the JSON header mutated as text, the length prefix
//! fixed or not).
//!
//! Every choice draws from `ovo_core::rng::Pcg32`, so a run is a pure
//! function of its seed.

use ovo_core::rng::Pcg32;

/// How a target's inputs are mutated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Byte-level mutations only.
    Binary,
    /// Text: token and line mutations, and byte-level ones.
    Text,
    /// PNG: chunk-aware mutations (CRC fixed), and byte-level ones.
    Png,
    /// safetensors: the JSON header mutated as text, the length prefix
    /// fixed or left stale; byte-level mutations of the first bytes.
    Safetensors,
}

/// Uniform in `0..n` (`n == 0` gives 0).
pub fn below(rng: &mut Pcg32, n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    if n <= u32::MAX as usize {
        rng.below(n as u32) as usize
    } else {
        ((u64::from(rng.next_u32()) << 32 | u64::from(rng.next_u32())) % n as u64) as usize
    }
}

fn chance(rng: &mut Pcg32, one_in: u32) -> bool {
    rng.below(one_in) == 0
}

const INTERESTING_8: [u8; 9] = [0, 1, 0x7f, 0x80, 0xff, 0x10, 0x20, 0x40, 0xfe];
const INTERESTING_32: [u32; 12] =
    [0, 1, 0x7f, 0x80, 0xff, 0x100, 0x7fff, 0x8000, 0xffff, 0x1_0000, 0x7fff_ffff, 0xffff_ffff];
const INTERESTING_64: [u64; 8] =
    [0, 1, 0xffff_ffff, 0x1_0000_0000, 0x7fff_ffff_ffff_ffff, 0x8000_0000_0000_0000, u64::MAX, 1 << 40];

/// Strings a text number is replaced by: non-finite and extreme values,
/// integers beyond u64, and things that almost parse.
pub const INTERESTING_NUMBERS: [&str; 31] = [
    "NaN", "nan", "inf", "-inf", "infinity", "-0", "0", "-1", "1e308", "-1e308", "1e309", "1e-320",
    "4.9e-324", "18446744073709551616", "18446744073709551615", "99999999999999999999999",
    "9223372036854775807", "-9223372036854775808", "4294967296", "0x10", "1e", "+", ".", "-", "1.0.0",
    "", "3.4028235e38", "1e38", "9223372036854775808", "4611686018427387904", "65536",
];

/// Separators and odd characters inserted into text.
pub const TEXT_DICT: [&[u8]; 20] = [
    b",", b"#", b":", b"\t", b" ", b"\n", b"\r", b"\r\n", b"\0", "\u{feff}".as_bytes(), "\u{e9}".as_bytes(), b"\xff",
    b"e", b"-", b".", b"+", b"# ", b"\n\n", b"P0:", b"'",
];

/// Applies 1 to 4 stacked mutations of `kind` to `data`; `others` are
/// inputs to splice from. The result is at most `max_len` bytes.
pub fn mutate(kind: Kind, data: &mut Vec<u8>, rng: &mut Pcg32, others: &[&[u8]], max_len: usize) {
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        match kind {
            Kind::Binary => byte_mutation(data, rng, others),
            Kind::Text => {
                if rng.below(10) < 6 {
                    text_mutation(data, rng, others)
                } else {
                    byte_mutation(data, rng, others)
                }
            }
            Kind::Png => {
                if chance(rng, 2) && png_mutation(data, rng) {
                } else {
                    byte_mutation(data, rng, others)
                }
            }
            Kind::Safetensors => safetensors_mutation(data, rng),
        }
    }
    data.truncate(max_len);
}

fn pick_range(rng: &mut Pcg32, len: usize) -> (usize, usize) {
    if len == 0 {
        return (0, 0);
    }
    let start = below(rng, len);
    let cap = (len - start).min(if chance(rng, 4) { len } else { 64 });
    let n = 1 + below(rng, cap.max(1));
    (start, (start + n).min(len))
}

/// One AFL-style havoc mutation.
pub fn byte_mutation(data: &mut Vec<u8>, rng: &mut Pcg32, others: &[&[u8]]) {
    let len = data.len();
    match rng.below(14) {
        0 if len > 0 => {
            let i = below(rng, len * 8);
            data[i / 8] ^= 1 << (i % 8);
        }
        1 if len > 0 => {
            let i = below(rng, len);
            data[i] = INTERESTING_8[below(rng, INTERESTING_8.len())];
        }
        2 if len >= 4 => {
            let i = below(rng, len - 3);
            let v = INTERESTING_32[below(rng, INTERESTING_32.len())];
            let b = if chance(rng, 2) { v.to_le_bytes() } else { v.to_be_bytes() };
            data[i..i + 4].copy_from_slice(&b);
        }
        3 if len >= 8 => {
            let i = below(rng, len - 7);
            let v = INTERESTING_64[below(rng, INTERESTING_64.len())];
            let b = if chance(rng, 2) { v.to_le_bytes() } else { v.to_be_bytes() };
            data[i..i + 8].copy_from_slice(&b);
        }
        4 if len > 0 => {
            let i = below(rng, len);
            data[i] = rng.next_u32() as u8;
        }
        5 if len > 0 => {
            let i = below(rng, len);
            let d = 1 + rng.below(35) as u8;
            data[i] = if chance(rng, 2) { data[i].wrapping_add(d) } else { data[i].wrapping_sub(d) };
        }
        6 if len >= 4 => {
            let i = below(rng, len - 3);
            let mut v = u32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
            let d = 1 + rng.below(35);
            v = if chance(rng, 2) { v.wrapping_add(d) } else { v.wrapping_sub(d) };
            data[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
        7 if len > 0 => {
            let (a, b) = pick_range(rng, len);
            data.drain(a..b);
        }
        8 => {
            let at = below(rng, len + 1);
            let n = 1 + below(rng, 64);
            let bytes: Vec<u8> = if chance(rng, 2) {
                vec![rng.next_u32() as u8; n]
            } else {
                (0..n).map(|_| rng.next_u32() as u8).collect()
            };
            data.splice(at..at, bytes);
        }
        9 if len > 0 => {
            let (a, b) = pick_range(rng, len);
            let chunk = data[a..b].to_vec();
            let at = below(rng, len + 1);
            data.splice(at..at, chunk);
        }
        10 if len > 1 => {
            let (a, b) = pick_range(rng, len);
            let chunk = data[a..b].to_vec();
            let at = below(rng, len - chunk.len() + 1);
            data[at..at + chunk.len()].copy_from_slice(&chunk);
        }
        11 if len > 0 => data.truncate(below(rng, len)),
        12 if !others.is_empty() => {
            let other = others[below(rng, others.len())];
            let cut_a = below(rng, len + 1);
            let cut_b = below(rng, other.len() + 1);
            data.truncate(cut_a);
            data.extend_from_slice(&other[cut_b..]);
        }
        _ => {
            // Swap two bytes (also the fallback for inputs too short for
            // the chosen mutation).
            if len > 1 {
                let (i, j) = (below(rng, len), below(rng, len));
                data.swap(i, j);
            } else {
                data.push(rng.next_u32() as u8);
            }
        }
    }
}

fn is_sep(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\r' | b',')
}

/// Byte ranges of the tokens of a text (runs of non-separators).
fn tokens(data: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, &b) in data.iter().enumerate() {
        match (is_sep(b), start) {
            (false, None) => start = Some(i),
            (true, Some(s)) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, data.len()));
    }
    out
}

/// Byte ranges of the lines, each with its newline.
fn lines(data: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut s = 0;
    for (i, &b) in data.iter().enumerate() {
        if b == b'\n' {
            out.push((s, i + 1));
            s = i + 1;
        }
    }
    if s < data.len() {
        out.push((s, data.len()));
    }
    out
}

fn looks_numeric(tok: &[u8]) -> bool {
    tok.iter().any(u8::is_ascii_digit)
}

/// One token- or line-level mutation of a text.
pub fn text_mutation(data: &mut Vec<u8>, rng: &mut Pcg32, others: &[&[u8]]) {
    let toks = tokens(data);
    let numeric: Vec<(usize, usize)> = toks.iter().copied().filter(|&(a, b)| looks_numeric(&data[a..b])).collect();
    let ls = lines(data);
    match rng.below(11) {
        0 | 1 if !numeric.is_empty() => {
            let (a, b) = numeric[below(rng, numeric.len())];
            let v = INTERESTING_NUMBERS[below(rng, INTERESTING_NUMBERS.len())];
            data.splice(a..b, v.bytes());
        }
        2 if !toks.is_empty() => {
            let (a, b) = toks[below(rng, toks.len())];
            let d = TEXT_DICT[below(rng, TEXT_DICT.len())];
            data.splice(a..b, d.iter().copied());
        }
        3 if !ls.is_empty() => {
            let (a, b) = ls[below(rng, ls.len())];
            data.drain(a..b);
        }
        4 if !ls.is_empty() => {
            let (a, b) = ls[below(rng, ls.len())];
            let line = data[a..b].to_vec();
            let at = ls[below(rng, ls.len())].0;
            data.splice(at..at, line);
        }
        5 if ls.len() > 1 => {
            let i = below(rng, ls.len());
            let j = below(rng, ls.len());
            let (i, j) = (i.min(j), i.max(j));
            if i != j {
                let (ai, bi) = ls[i];
                let (aj, bj) = ls[j];
                let mut out = data[..ai].to_vec();
                out.extend_from_slice(&data[aj..bj]);
                out.extend_from_slice(&data[bi..aj]);
                out.extend_from_slice(&data[ai..bi]);
                out.extend_from_slice(&data[bj..]);
                *data = out;
            }
        }
        6 if !toks.is_empty() => {
            // Add a field: a copy of a token (or an interesting number)
            // after another token.
            let (_, b) = toks[below(rng, toks.len())];
            let mut field = vec![b' '];
            if chance(rng, 2) {
                let (c, d) = toks[below(rng, toks.len())];
                field.extend_from_slice(&data[c..d]);
            } else {
                field.extend_from_slice(INTERESTING_NUMBERS[below(rng, INTERESTING_NUMBERS.len())].as_bytes());
            }
            data.splice(b..b, field);
        }
        7 if !toks.is_empty() => {
            // Remove a field with the separator before it.
            let (mut a, b) = toks[below(rng, toks.len())];
            while a > 0 && matches!(data[a - 1], b' ' | b'\t' | b',') {
                a -= 1;
            }
            data.drain(a..b);
        }
        8 => {
            let at = below(rng, data.len() + 1);
            let d = TEXT_DICT[below(rng, TEXT_DICT.len())];
            data.splice(at..at, d.iter().copied());
        }
        9 if !numeric.is_empty() => {
            // Perturb one digit of a number.
            let (a, b) = numeric[below(rng, numeric.len())];
            let digits: Vec<usize> = (a..b).filter(|&i| data[i].is_ascii_digit()).collect();
            if !digits.is_empty() {
                let i = digits[below(rng, digits.len())];
                data[i] = b'0' + rng.below(10) as u8;
            }
        }
        10 if !others.is_empty() => {
            // Splice lines of another input.
            let other = others[below(rng, others.len())];
            let ol = lines(other);
            if !ol.is_empty() {
                let (a, b) = ol[below(rng, ol.len())];
                let at = ls.get(below(rng, ls.len() + 1)).map_or(data.len(), |l| l.0);
                data.splice(at..at, other[a..b].iter().copied());
            }
        }
        _ => byte_mutation(data, rng, others),
    }
}

/// CRC-32 (ISO-HDLC, as PNG uses).
pub fn crc32(parts: &[&[u8]]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for part in parts {
        for &b in *part {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
    }
    !c
}

/// A PNG's chunks (type, data) after the 8-byte signature; `None` if the
/// file does not parse as a chunk list.
pub fn png_chunks(data: &[u8]) -> Option<Vec<([u8; 4], Vec<u8>)>> {
    if data.len() < 8 {
        return None;
    }
    let mut out = Vec::new();
    let mut i = 8;
    while i + 12 <= data.len() {
        let n = u32::from_be_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]) as usize;
        let ty = [data[i + 4], data[i + 5], data[i + 6], data[i + 7]];
        let end = i.checked_add(8)?.checked_add(n)?;
        if end + 4 > data.len() {
            return None;
        }
        out.push((ty, data[i + 8..end].to_vec()));
        i = end + 4;
    }
    (i == data.len() && !out.is_empty()).then_some(out)
}

/// Reassembles a PNG from its chunks with correct lengths and CRCs.
pub fn png_assemble(signature: &[u8], chunks: &[([u8; 4], Vec<u8>)]) -> Vec<u8> {
    let mut out = signature.to_vec();
    for (ty, d) in chunks {
        out.extend_from_slice(&(d.len() as u32).to_be_bytes());
        out.extend_from_slice(ty);
        out.extend_from_slice(d);
        out.extend_from_slice(&crc32(&[ty, d]).to_be_bytes());
    }
    out
}

/// A chunk-aware PNG mutation; false when the input is no longer a chunk
/// list (the caller then mutates bytes).
fn png_mutation(data: &mut Vec<u8>, rng: &mut Pcg32) -> bool {
    let Some(mut chunks) = png_chunks(data) else {
        return false;
    };
    let n = chunks.len();
    match rng.below(6) {
        0 => {
            // IHDR: width, height, bit depth, colour type, interlace.
            if let Some((_, d)) = chunks.iter_mut().find(|(t, d)| t == b"IHDR" && d.len() >= 13) {
                match rng.below(5) {
                    0 | 1 => {
                        let at = 4 * rng.below(2) as usize;
                        let v = [0u32, 1, 2, 7, 8, 255, 0xffff, 0x1_0000, 0x7fff_ffff, 0xffff_ffff, 46341, 1 << 20]
                            [below(rng, 12)];
                        d[at..at + 4].copy_from_slice(&v.to_be_bytes());
                    }
                    2 => d[8] = [0u8, 1, 2, 3, 4, 8, 16, 32, 255][below(rng, 9)],
                    3 => d[9] = [0u8, 1, 2, 3, 4, 5, 6, 7, 255][below(rng, 9)],
                    _ => d[12] = rng.below(3) as u8,
                }
            }
        }
        1 | 2 => {
            // The data of one chunk, byte-mutated, CRC fixed.
            let i = below(rng, n);
            byte_mutation(&mut chunks[i].1, rng, &[]);
        }
        3 => {
            let i = below(rng, n);
            let c = chunks[i].clone();
            let at = below(rng, n + 1);
            chunks.insert(at, c);
        }
        4 if n > 1 => {
            chunks.remove(below(rng, n));
        }
        _ => {
            let (i, j) = (below(rng, n), below(rng, n));
            chunks.swap(i, j);
        }
    }
    let sig = data[..8].to_vec();
    *data = png_assemble(&sig, &chunks);
    true
}

/// A safetensors mutation: the JSON header as text (length prefix fixed
/// in 3 of 4 cases), or the prefix itself, or a truncation.
fn safetensors_mutation(data: &mut Vec<u8>, rng: &mut Pcg32) {
    let hlen = data.get(..8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize);
    let Some(hlen) = hlen.filter(|&h| h.checked_add(8).is_some_and(|end| end <= data.len())) else {
        // Not a well-formed prefix any more: mutate the first bytes only.
        let head = data.len().min(4096);
        let mut h = data[..head].to_vec();
        byte_mutation(&mut h, rng, &[]);
        data.splice(..head, h);
        return;
    };
    match rng.below(8) {
        0 => {
            let mut p = data[..8].to_vec();
            byte_mutation(&mut p, rng, &[]);
            p.resize(8, 0);
            data[..8].copy_from_slice(&p);
        }
        1 => data.truncate(below(rng, data.len())),
        _ => {
            let mut header = data[8..8 + hlen].to_vec();
            if chance(rng, 4) {
                byte_mutation(&mut header, rng, &[]);
            } else {
                text_mutation(&mut header, rng, &[]);
            }
            let len = if chance(rng, 4) { hlen as u64 } else { header.len() as u64 };
            let mut out = len.to_le_bytes().to_vec();
            out.extend_from_slice(&header);
            out.extend_from_slice(&data[8 + hlen..]);
            *data = out;
        }
    }
}

/// Structure read from fuzz bytes (for targets that build calls rather
/// than parse files): each read consumes bytes, exhausted input reads 0.
pub struct Bytes<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Bytes<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Bytes { data, at: 0 }
    }
    pub fn u8(&mut self) -> u8 {
        let v = self.data.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        v
    }
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    /// `0..n` from one byte (n <= 256) or four.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else if n <= 256 {
            self.u8() as usize % n
        } else {
            self.u32() as usize % n
        }
    }
    pub fn exhausted(&self) -> bool {
        self.at >= self.data.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_png_iend_chunk() {
        // Every PNG ends with IEND, whose CRC is AE 42 60 82.
        assert_eq!(crc32(&[b"IEND", b""]), 0xae42_6082);
    }

    #[test]
    fn png_chunks_round_trip() {
        let chunks = vec![(*b"IHDR", vec![1u8; 13]), (*b"IEND", vec![])];
        let sig = b"\x89PNG\r\n\x1a\n";
        let png = png_assemble(sig, &chunks);
        assert_eq!(png_chunks(&png), Some(chunks));
        assert_eq!(png_chunks(&png[..png.len() - 1]), None);
    }

    #[test]
    fn text_tokens_and_lines() {
        let t = b"1 2,3\n# x\n4";
        assert_eq!(tokens(t), vec![(0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11)]);
        assert_eq!(lines(t), vec![(0, 6), (6, 10), (10, 11)]);
    }

    #[test]
    fn mutation_is_a_pure_function_of_the_seed() {
        let seed = b"P0: 1 2 3\nP1: 4 5 6\n".to_vec();
        let run = |s: u64| {
            let mut rng = Pcg32::new(s, 1);
            let mut d = seed.clone();
            for _ in 0..50 {
                mutate(Kind::Text, &mut d, &mut rng, &[&seed], 1 << 16);
            }
            d
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }
}
