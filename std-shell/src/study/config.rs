//! The study file (TOML) and its checked form, the [`Plan`]: every
//! problem a user can make in the file (an unknown configuration, a
//! missing sequence folder, a peer without its Python) is an error here,
//! before the first run starts, so that a study never fails an hour in
//! for a typo.
//!
//! ```toml
//! title = "ovo on held-out data"
//! configurations = ["peer", "no-adaptation", "without-rds", "without-pu", "full", "full-gn"]
//! python = "../venv/bin/python"     # the peer's interpreter (numpy, opencv)
//! jobs = 2
//!
//! [[sequence]]
//! path = "../../shared/data/kitti-odometry/sequences/06"   # relative to this file
//! frames = 51
//! group = "KITTI"
//!
//! [[sequence]]
//! synth = { domain = "street", seed = 950, frames = 30 }   # rendered by ovo-synth
//! group = "street (held out)"
//!
//! [[configuration]]            # more configurations: ovo run's own options
//! name = "four-iterations"
//! args = ["--iters", "4"]
//! ```

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

/// The configurations the study knows by name, in the paper's ablation
/// order: what `ovo run` adds to its defaults for each.
pub const BUILT_IN: &[(&str, &[&str], &str)] = &[
    ("peer", &[], "the classic OpenCV VO (tools/reference/classic_vo.py) on the same frames"),
    ("no-adaptation", &["--adapt", "off"], "ovo without online adaptation (the pretrained networks)"),
    ("without-rds", &["--no-refined-depth-supervision"], "ovo adapting w/o RDS (no refined-depth supervision)"),
    ("without-pu", &["--no-photometric-uncertainty"], "ovo adapting w/o PU (Gamma fixed to 1 in the photometric loss)"),
    ("full", &[], "full ovo (`ovo run`'s defaults)"),
    ("full-gn", &["--gn-iters", "3"], "full ovo with the targets refined by 3 Gauss-Newton iterations"),
];

/// Options the study sets on every `ovo run` itself.
const RESERVED: &[&str] = &["--sequence", "--out", "--json", "--format", "--frames", "--keyframe-depths", "--eval", "--plot", "--resume"];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StudyFile {
    title: Option<String>,
    configurations: Option<Vec<String>>,
    #[serde(default)]
    configuration: Vec<CustomConfig>,
    #[serde(default)]
    sequence: Vec<SequenceSpec>,
    python: Option<String>,
    peer_script: Option<String>,
    jobs: Option<usize>,
    /// Configuration whose first keyframe the depth figure shows.
    figure: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CustomConfig {
    name: String,
    args: Vec<String>,
    description: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SequenceSpec {
    path: Option<String>,
    synth: Option<SynthSpec>,
    frames: Option<usize>,
    name: Option<String>,
    group: Option<String>,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SynthSpec {
    pub domain: String,
    pub seed: u64,
    pub frames: usize,
}

impl SynthSpec {
    /// ovo-synth's options for this sequence: street in KITTI layout at
    /// 128x416, indoor in TUM layout at 192x256 (the sizes ovo runs at).
    pub fn args(&self) -> Vec<String> {
        let (format, size) = if self.domain == "street" { ("kitti", "128x416") } else { ("tum", "192x256") };
        ["--domain", &self.domain, "--frames", &self.frames.to_string(), "--seed", &self.seed.to_string(), "--format", format, "--size", size].iter().map(|s| s.to_string()).collect()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    Folder(PathBuf),
    /// Rendered into the study's output folder before the runs.
    Synth(SynthSpec),
}

#[derive(Clone, Debug)]
pub struct PlannedSequence {
    /// Unique; names the sequence's output folder.
    pub name: String,
    pub group: String,
    pub source: Source,
    pub frames: Option<usize>,
    /// The folder as the study file spells it (for the report: no
    /// machine's absolute path).
    pub given: String,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ConfigKind {
    Peer,
    Ovo(Vec<String>),
}

#[derive(Clone, Debug)]
pub struct Config {
    pub name: String,
    pub kind: ConfigKind,
    pub description: String,
}

#[derive(Clone, Debug)]
pub struct Plan {
    pub title: String,
    pub sequences: Vec<PlannedSequence>,
    pub configs: Vec<Config>,
    /// The peer's interpreter and script (only when a configuration is the peer).
    pub peer: Option<(PathBuf, PathBuf)>,
    pub jobs: usize,
    pub figure: Option<String>,
}

/// Reads and checks `path`; `exe_dir` is where ovo (and ovo-synth) live.
/// Checks nothing that needs a run; [`Plan::check_inputs`] opens the
/// sequences and asks the peer's Python for its modules.
pub fn read(path: &Path) -> Result<Plan> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read the study file {}", path.display()))?;
    let file: StudyFile = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.to_string().trim_end()))?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let base = if base.as_os_str().is_empty() { PathBuf::from(".") } else { base };
    plan(file, &base).with_context(|| format!("study file {}", path.display()))
}

/// `${NAME}` expands from the environment (an unset one is an error);
/// a relative result is relative to the study file's folder.
fn resolve(base: &Path, s: &str) -> Result<PathBuf> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find("${") {
        out.push_str(&rest[..i]);
        let Some(j) = rest[i..].find('}') else { bail!("`{s}`: unclosed ${{") };
        let name = &rest[i + 2..i + j];
        let v = std::env::var(name).map_err(|_| anyhow::anyhow!("`{s}`: environment variable {name} is not set"))?;
        out.push_str(&v);
        rest = &rest[i + j + 1..];
    }
    out.push_str(rest);
    let p = PathBuf::from(out);
    Ok(if p.is_absolute() { p } else { base.join(p) })
}

fn plan(file: StudyFile, base: &Path) -> Result<Plan> {
    // Configurations: built-in names and the file's own.
    let mut customs = Vec::new();
    for c in &file.configuration {
        if c.name.is_empty() || !c.name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
            bail!("configuration name `{}`: use letters, digits, '-' and '_' (it names a folder)", c.name);
        }
        if BUILT_IN.iter().any(|(n, ..)| *n == c.name) {
            bail!("configuration `{}` is built in; give yours another name", c.name);
        }
        if let Some(r) = c.args.iter().find(|a| RESERVED.contains(&a.split('=').next().unwrap_or(""))) {
            bail!("configuration `{}`: {r} is set by the study itself", c.name);
        }
        customs.push(Config { name: c.name.clone(), kind: ConfigKind::Ovo(c.args.clone()), description: c.description.clone().unwrap_or_else(|| format!("ovo run {}", c.args.join(" "))) });
    }
    let names = file.configurations.unwrap_or_else(|| {
        let mut v: Vec<String> = BUILT_IN.iter().map(|(n, ..)| n.to_string()).collect();
        v.extend(customs.iter().map(|c| c.name.clone()));
        v
    });
    if names.is_empty() {
        bail!("`configurations` is empty: nothing to run");
    }
    let mut configs: Vec<Config> = Vec::new();
    for n in &names {
        if configs.iter().any(|c| &c.name == n) {
            bail!("configuration `{n}` is listed twice");
        }
        let c = if let Some((name, args, what)) = BUILT_IN.iter().find(|(b, ..)| b == n) {
            Config {
                name: name.to_string(),
                kind: if *name == "peer" { ConfigKind::Peer } else { ConfigKind::Ovo(args.iter().map(|s| s.to_string()).collect()) },
                description: what.to_string(),
            }
        } else if let Some(c) = customs.iter().find(|c| &c.name == n) {
            c.clone()
        } else {
            let known: Vec<&str> = BUILT_IN.iter().map(|(b, ..)| *b).chain(customs.iter().map(|c| c.name.as_str())).collect();
            bail!("unknown configuration `{n}` (known: {})", known.join(", "));
        };
        configs.push(c);
    }

    // Sequences.
    if file.sequence.is_empty() {
        bail!("no [[sequence]]: nothing to run on");
    }
    let mut sequences: Vec<PlannedSequence> = Vec::new();
    for (i, s) in file.sequence.iter().enumerate() {
        let what = || format!("sequence {} ({})", i + 1, s.name.clone().or(s.path.clone()).unwrap_or_else(|| "synth".into()));
        let (source, default_name) = match (&s.path, &s.synth) {
            (Some(p), None) => {
                let dir = resolve(base, p).with_context(what)?;
                if !dir.is_dir() {
                    bail!("{}: sequence folder {} does not exist", what(), dir.display());
                }
                let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| format!("sequence-{}", i + 1));
                (Source::Folder(dir), name)
            }
            (None, Some(sy)) => {
                if sy.domain != "street" && sy.domain != "indoor" {
                    bail!("{}: synth domain `{}` (street or indoor)", what(), sy.domain);
                }
                if sy.frames < 2 {
                    bail!("{}: synth frames {} (at least 2)", what(), sy.frames);
                }
                (Source::Synth(sy.clone()), format!("{}-{}", sy.domain, sy.seed))
            }
            (Some(_), Some(_)) => bail!("{}: give either `path` or `synth`, not both", what()),
            (None, None) => bail!("{}: needs `path` (a folder ovo run reads) or `synth`", what()),
        };
        if let Some(f) = s.frames {
            if f < 2 {
                bail!("{}: frames {f} (at least 2)", what());
            }
        }
        let name = s.name.clone().unwrap_or(default_name);
        if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
            bail!("{}: name `{name}` cannot name a folder", what());
        }
        if sequences.iter().any(|q| q.name == name) {
            bail!("{}: two sequences are named `{name}`; give one a `name`", what());
        }
        let group = s.group.clone().unwrap_or_else(|| name.clone());
        let given = match (&s.path, &s.synth) {
            (Some(p), _) => p.clone(),
            (_, Some(sy)) => format!("ovo-synth {}", sy.args().join(" ")),
            _ => String::new(),
        };
        sequences.push(PlannedSequence { name, group, source, frames: s.frames, given });
    }

    let peer = if configs.iter().any(|c| c.kind == ConfigKind::Peer) {
        let python = match &file.python {
            Some(p) if p.contains('/') => resolve(base, p)?,
            Some(p) => PathBuf::from(p),
            None => PathBuf::from(std::env::var("OVO_PYTHON").unwrap_or_else(|_| "python3".into())),
        };
        let script = match &file.peer_script {
            Some(p) => resolve(base, p)?,
            None => find_peer_script()?,
        };
        if !script.is_file() {
            bail!("the peer's script {} does not exist", script.display());
        }
        Some((python, script))
    } else {
        None
    };
    if let Some(f) = &file.figure {
        if !configs.iter().any(|c| &c.name == f && c.kind != ConfigKind::Peer) {
            bail!("figure = `{f}`: not one of this study's ovo configurations");
        }
    }
    let figure = file.figure.clone().or_else(|| {
        ["full", "no-adaptation"].iter().find(|n| configs.iter().any(|c| c.name == **n)).map(|s| s.to_string()).or_else(|| configs.iter().find(|c| c.kind != ConfigKind::Peer).map(|c| c.name.clone()))
    });
    let jobs = file.jobs.unwrap_or(1);
    if jobs == 0 {
        bail!("jobs = 0: at least 1");
    }
    Ok(Plan { title: file.title.unwrap_or_else(|| "ovo study".into()), sequences, configs, peer, jobs, figure })
}

/// `tools/reference/classic_vo.py` in the working directory's checkout, in
/// the one the executable sits in (`target/...`), or in the source tree it
/// was compiled from (a build with its target folder elsewhere).
fn find_peer_script() -> Result<PathBuf> {
    let rel = Path::new("tools/reference/classic_vo.py");
    let mut tried = vec![rel.to_path_buf()];
    if rel.is_file() {
        return Ok(rel.to_path_buf());
    }
    if let Ok(exe) = std::env::current_exe() {
        for up in exe.ancestors().skip(1).take(4) {
            let p = up.join(rel);
            if p.is_file() {
                return Ok(p);
            }
            tried.push(p);
        }
    }
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    if source.is_file() {
        return Ok(source);
    }
    tried.push(source);
    bail!("the peer's script tools/reference/classic_vo.py was not found (tried {}); set peer_script", tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))
}

impl Plan {
    /// What needs the outside world, still before any run: every folder
    /// opens as a sequence with ground-truth poses, ovo-synth exists when
    /// a sequence is rendered, and the peer's Python imports numpy and cv2.
    pub fn check_inputs(&self, synth_exe: &Path) -> Result<()> {
        for s in &self.sequences {
            match &s.source {
                Source::Folder(dir) => {
                    let seq = crate::datasets::open(dir).with_context(|| format!("sequence `{}`", s.name))?;
                    if seq.len() < 2 {
                        bail!("sequence `{}` ({}): {} frames, at least 2 needed", s.name, dir.display(), seq.len());
                    }
                    let n = s.frames.unwrap_or(seq.len()).min(seq.len());
                    for i in 0..n {
                        if seq.gt_pose(i).with_context(|| format!("sequence `{}`", s.name))?.is_none() {
                            bail!("sequence `{}` ({}): no ground-truth pose for frame {i}; a study scores every run against ground truth", s.name, dir.display());
                        }
                    }
                }
                Source::Synth(_) => {
                    if !synth_exe.is_file() {
                        bail!("sequence `{}` is rendered by ovo-synth, which is not at {} (cargo build --release builds it)", s.name, synth_exe.display());
                    }
                }
            }
        }
        if let Some((python, _)) = &self.peer {
            let out = std::process::Command::new(python).args(["-c", "import numpy, cv2"]).output();
            match out {
                Ok(o) if o.status.success() => {}
                Ok(o) => bail!("the peer needs numpy and opencv in {}: {}", python.display(), String::from_utf8_lossy(&o.stderr).trim().lines().last().unwrap_or("")),
                Err(e) => bail!("the peer's Python {} does not run: {e} (set `python` in the study file or $OVO_PYTHON)", python.display()),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Plan> {
        let file: StudyFile = toml::from_str(s).map_err(|e| anyhow::anyhow!("{e}"))?;
        plan(file, Path::new("."))
    }

    #[test]
    fn unknown_configuration_names_the_known_ones() {
        let e = parse("configurations = [\"full\", \"fulll\"]\n[[sequence]]\nsynth = { domain = \"street\", seed = 1, frames = 3 }\n").unwrap_err().to_string();
        assert!(e.contains("unknown configuration `fulll`") && e.contains("without-rds"), "{e}");
    }

    #[test]
    fn missing_folder_and_unknown_keys_are_errors() {
        let e = parse("configurations = [\"full\"]\n[[sequence]]\npath = \"no/such/folder\"\n").unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        assert!(parse("configurations = [\"full\"]\nframez = 3\n").is_err());
    }

    #[test]
    fn custom_configurations_may_not_set_what_the_study_sets() {
        let e = parse("[[configuration]]\nname = \"x\"\nargs = [\"--frames\", \"3\"]\n[[sequence]]\nsynth = { domain = \"indoor\", seed = 1, frames = 3 }\n").unwrap_err().to_string();
        assert!(e.contains("--frames is set by the study"), "{e}");
    }

    #[test]
    fn default_configurations_are_the_ablation_ladder_and_synth_names_are_unique() {
        let p = parse("[[sequence]]\nsynth = { domain = \"indoor\", seed = 1, frames = 3 }\n[[sequence]]\nsynth = { domain = \"indoor\", seed = 2, frames = 3 }\n").unwrap();
        let names: Vec<&str> = p.configs.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["peer", "no-adaptation", "without-rds", "without-pu", "full", "full-gn"]);
        assert_eq!(p.sequences[1].name, "indoor-2");
        let e = parse("configurations = [\"full\"]\n[[sequence]]\nsynth = { domain = \"indoor\", seed = 1, frames = 3 }\n[[sequence]]\nsynth = { domain = \"indoor\", seed = 1, frames = 5 }\n").unwrap_err().to_string();
        assert!(e.contains("two sequences are named"), "{e}");
    }
}
