//! The service's log: one line per event on standard error, and the same event through
//! `tracing` for a process that installs a subscriber.
//!
//! Refusals, token-file changes and shutdown must reach an operator even when nothing set up
//! `tracing` (`stellar serve` does not), so they are written to standard error directly.

use std::fmt::Arguments;

/// An event an operator should see (a token file reloaded, the service stopping).
pub(crate) fn info(message: Arguments<'_>) {
    eprintln!("stellar-ingest: {message}");
    tracing::info!("{message}");
}

/// A refused request or a degraded state the service works around.
pub(crate) fn warn(message: Arguments<'_>) {
    eprintln!("stellar-ingest: warning: {message}");
    tracing::warn!("{message}");
}

/// Something that needs an operator (a tokens file gone or malformed).
pub(crate) fn error(message: Arguments<'_>) {
    eprintln!("stellar-ingest: error: {message}");
    tracing::error!("{message}");
}
