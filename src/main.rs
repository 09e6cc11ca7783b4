//! The `robokeygen` command: a thin clap layer over the library.

mod cli;

use clap::Parser;

fn main() {
    robokeygen::cpu::tune_process();
    robokeygen::gpu::device::quiet_headless_loader();
    let args = cli::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("error: {e:#}");
        std::process::exit(cli::exit_code(&e));
    }
}
