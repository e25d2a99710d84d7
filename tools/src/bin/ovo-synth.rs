fn main() { eprintln!("ovo-synth: not built yet"); std::process::exit(1) }
