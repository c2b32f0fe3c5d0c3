//! Running a command-line tool (espeak-ng, `aplay`) to its end.

use tokio::process::Command;

use crate::AudioError;

/// Runs a tool to its end (killed if the caller gives up); a failure says what it printed.
pub(crate) async fn run_tool(command: &mut Command) -> Result<(), AudioError> {
    let program = command.as_std().get_program().to_string_lossy().into_owned();
    let output = match command.kill_on_drop(true).output().await {
        Ok(output) => output,
        Err(source) => return Err(AudioError::ToolMissing { program, source }),
    };
    if output.status.success() {
        Ok(())
    } else {
        let stderr = String::from_utf8_lossy(&output.stderr).trim().to_owned();
        Err(AudioError::ToolFailed { program, status: output.status, stderr })
    }
}
