//! The polling backend (for NFS/SMB shares that deliver no events) finds drops and publishes on
//! its own: the reconciliation scan is set to an hour, so only polling can see them.

use std::time::Duration;

use audio2rig_core::formats::keys;
use audio2rig_tests::daemon::{DaemonProc, Show, models, quick_config_with, wait_for};

#[test]
fn polling_finds_publishes_and_drops_without_native_events() {
    let config = quick_config_with("", "poll")
        .replace("reconcile_interval = \"3s\"", "reconcile_interval = \"1h\"");
    let show = Show::with_config(&config);
    let d = DaemonProc::start(&show.config);
    // Published after the start: only the poller can find them.
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    wait_for("a first model", Duration::from_secs(180), Some(&d), || {
        models(&d, "sam").0.is_some()
    });
    show.drop_wav("sq010", "sh020", "polled", 5, 3.0);
    let out = show.keys_path("sq010", "sh020", "polled");
    wait_for(
        "polled.keys.json",
        Duration::from_secs(60),
        Some(&d),
        || out.exists(),
    );
    keys::read(&out).expect("a valid key file");
}
