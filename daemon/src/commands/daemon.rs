//! `audio2rig daemon`: its config, the role override, and the daemon's own runtime.

use std::path::PathBuf;

use audio2rig_core::device::DeviceChoice;

#[derive(Debug, clap::Args)]
pub struct DaemonArgs {
    /// The daemon's config (TOML; see daemon/config.example.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// What this daemon does (overrides the config's `role`): `watch` scans and enqueues (and
    /// ingests), never training or inferring; `work` claims its `kinds`; `all` (default) both.
    #[arg(long, value_enum)]
    pub role: Option<crate::service::config::Role>,
}

/// Runs the daemon until a signal stops it (docs/daemon.md), then ends the process: 0 after a
/// clean stop, 1 after an error.
pub fn run(args: &DaemonArgs, device: DeviceChoice) -> ! {
    let (config, role) = (&args.config, args.role);
    let local_offset = time::UtcOffset::current_local_offset().unwrap_or(time::UtcOffset::UTC);
    let result = (|| -> anyhow::Result<()> {
        device.resolve()?;
        let mut config = crate::service::config::Config::load(config)?;
        if let Some(role) = role {
            config = config.with_role(role)?;
        }
        let rt = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .thread_name("audio2rig-daemon")
            .build()?;
        let result = rt.block_on(crate::service::daemon::run(
            config,
            crate::service::state::DaemonOptions {
                local_offset,
                device,
            },
        ));
        // A training that outlived the stop's wait (`shutdown_timeout`) still runs on a blocking
        // thread: do not wait for it.
        rt.shutdown_timeout(std::time::Duration::from_secs(1));
        result
    })();
    let code = match result {
        Ok(()) => 0,
        Err(err) => {
            eprintln!("error: {}", crate::cli::report(&err));
            1
        }
    };
    // A training that did not stop within `shutdown_timeout` is still inside libtorch. Ending the
    // process the usual way runs C++'s static destructors under it, and libtorch then aborts on
    // a freed tensor (seen in CI: SIGABRT after "daemon stopped"). The daemon has closed its
    // database and released its lock by now; the logs go to stderr unbuffered.
    use std::io::Write;
    let _ = std::io::stdout().flush();
    let _ = std::io::stderr().flush();
    // SAFETY: `_exit` ends the process at once, without running atexit handlers or static
    // destructors; nothing of this process is left to finish but the abandoned work.
    unsafe { libc::_exit(code) }
}
