//! What a command prints: stdout is for command output (the log goes to stderr).

/// Command output; a closed pipe ends the command quietly instead of a panic.
pub fn print_stdout(text: &str) {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    if let Err(error) = out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // The reader went away (`botronka people list | head`): the command is over, quietly.
        if error.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("botronka: cannot write to stdout: {error}");
        std::process::exit(1);
    }
}
