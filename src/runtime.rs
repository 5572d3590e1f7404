//! Process set-up shared by every subcommand.

use anyhow::{Context, Result};

/// libgomp (inside libtorch) reads `OMP_WAIT_POLICY` when it is loaded,
/// before `main`; spinning threads make 2-core training ~5x slower. When the
/// variable is unset, re-execute this binary with it set to `PASSIVE`.
pub fn ensure_passive_openmp() -> Result<()> {
    const VAR: &str = "OMP_WAIT_POLICY";
    if std::env::var_os(VAR).is_some() {
        return Ok(());
    }
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe().context("locating the vlaguard binary to re-execute it")?;
    let err = std::process::Command::new(exe).args(std::env::args_os().skip(1)).env(VAR, "PASSIVE").exec();
    Err(err).context("re-executing vlaguard with OMP_WAIT_POLICY=PASSIVE")
}

/// Logs to stderr, filtered by `RUST_LOG` (default: info for us, warn for zenoh).
pub fn init_tracing() {
    vlaguard_node::init_tracing();
}
