//! The `ovo` command: dispatches to one module of `ovo::cli` per subcommand.

use std::process::ExitCode;

const USAGE: &str = "\
ovo: open-world visual odometry

usage: ovo <command> [options]     (ovo <command> --help for its options)

commands:
  bench        benchmarks (gemm, nets), optionally as JSON
  pose2        relative pose of two views from pixel correspondences
  pnp          pose from 3D-2D correspondences
  eval         trajectory metrics (ATE, RPE, KITTI t_err/r_err)
  eval-depth   depth metrics against ground truth
  eval-nets    FlowNet per frame gap (both ways, warm and cold) or DepthNet abs_rel on held-out sequences
  export       a sequence's frames as the networks see them, for peers
  pretrain     pretrain FlowNet or DepthNet on sequences with ground truth
  run          visual odometry over a sequence: networks with online adaptation
               (--flow net --depth net) or ORACLE inputs from ground truth
  study        sequences x configurations (peer, ablations, full ovo) into one
               report: tables, results.json, pictures
";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(command) = args.first().map(String::as_str) else {
        eprint!("{USAGE}");
        return ExitCode::from(2);
    };
    let result = match command {
        "bench" => ovo::cli::bench::run(&args),
        "pose2" => ovo::cli::pose::run_pose2(&args),
        "pnp" => ovo::cli::pose::run_pnp(&args),
        "eval" => ovo::cli::eval::run_eval(&args),
        "eval-depth" => ovo::cli::eval::run_eval_depth(&args),
        "eval-nets" => ovo::cli::eval_nets::run(&args),
        "export" => ovo::cli::export::run(&args),
        "pretrain" => ovo::cli::pretrain::run(&args),
        "run" => ovo::cli::run::run(&args),
        "study" => ovo::cli::study::run(&args),
        "-h" | "--help" | "help" => {
            print!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        "-V" | "--version" => {
            println!("ovo {}", env!("CARGO_PKG_VERSION"));
            return ExitCode::SUCCESS;
        }
        other => {
            eprintln!("ovo: unknown command `{other}`\n\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ovo {command}: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
