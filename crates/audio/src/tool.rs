//! Running a command-line tool (espeak-ng, `aplay`) to its end.

use tokio::process::Command;

/// Runs a tool to its end (killed if the caller gives up); a failure says what it printed.
pub(crate) async fn run_tool(command: &mut Command) -> Result<(), String> {
    let program = command.as_std().get_program().to_string_lossy().into_owned();
    let output = command.kill_on_drop(true).output().await.map_err(|error| format!("cannot run {program}: {error}"))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(format!("{program} failed ({}): {}", output.status, String::from_utf8_lossy(&output.stderr).trim()))
    }
}
