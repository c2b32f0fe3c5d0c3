//! The subcommands' bodies, one module each; `cli.rs` only parses the command line and dispatches.
//! Each prints its output on stdout through [`crate::output::print_stdout`] and returns its exit code.

pub(crate) mod chat;
pub(crate) mod config;
pub(crate) mod faces;
pub(crate) mod listen;
pub(crate) mod people;
pub(crate) mod replay;
pub(crate) mod robot;
pub(crate) mod selftest;

use anyhow::Context as _;
use tokio_util::sync::CancellationToken;

pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")
}

/// Cancels `token` on SIGINT or SIGTERM.
pub(crate) async fn cancel_on_signal(token: CancellationToken) {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = terminate => {}
    }
    tracing::info!("signal received; shutting down");
    token.cancel();
}
