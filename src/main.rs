fn main() -> std::process::ExitCode {
    botronka::cli::main()
}
