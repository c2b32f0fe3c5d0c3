//! `botronka`: the companion robot's runtime for the Raspberry Pi 5, one binary for every job.
//!
//! `botronka run` drives the robot on its hardware and `botronka sim` runs the same supervised
//! children in a simulated world; `soak`, `selftest`, `replay`, `listen`, `chat`, `people`,
//! `check-config`, `faces`, `console-token` and `safe-stop` are the tools around them
//! (`botronka --help` lists them all). The code lives in the `botronka` library: this file only
//! calls [`botronka::cli::main`], which parses the command line and returns the exit code
//! (0 success, 1 failure, 2 usage error, 78 bad configuration).

fn main() -> std::process::ExitCode {
    botronka::cli::main()
}
