//! One module per `ovo` subcommand. Each `run(args)` gets the arguments
//! starting with the subcommand's own name (as clap's `try_parse_from` wants).

pub mod bench;
pub mod eval;
pub mod eval_nets;
pub mod export;
pub mod keyframe_dump;
pub mod pose;
pub mod pretrain;
pub mod run;
pub mod progress;
pub mod run_log;
pub mod study;

/// The network shape options `ovo pretrain` and `ovo eval-nets` share.
#[derive(clap::Args, Debug)]
pub struct NetShapeArgs {
    /// Network input size HxW (FlowNet: multiples of 8; DepthNet: of 32).
    #[arg(long, default_value = "128x416")]
    pub size: String,
    /// FlowNet GRU iterations.
    #[arg(long, default_value_t = 8)]
    pub iters: usize,
    /// DepthNet width multiplier.
    #[arg(long, default_value_t = 0.5)]
    pub width: f32,
}

/// Parses a subcommand's arguments with clap: `--help` and `--version` are
/// printed and end the command successfully (`None`); any other parse
/// error is returned without clap's "error: " prefix (main adds its own).
pub fn parse_args<T: clap::Parser>(args: &[String]) -> anyhow::Result<Option<T>> {
    match T::try_parse_from(args) {
        Ok(a) => Ok(Some(a)),
        Err(e) if matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) => {
            e.print()?;
            Ok(None)
        }
        Err(e) => Err(anyhow::anyhow!("{}", e.render().to_string().trim_start_matches("error: ").trim_end())),
    }
}
