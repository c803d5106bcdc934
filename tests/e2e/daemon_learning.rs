//! The daemon learns from publishes: two shots make a first model; a third publish triggers one
//! incremental retrain; a v002 of a shot replaces its v001 in the next model's manifest.

use std::time::Duration;

use audio2rig_tests::daemon::{DaemonProc, Show, models, quick_config, wait_for};
use audio2rig_tests::run_ok;

fn model_list(show: &Show) -> Vec<serde_json::Value> {
    let out = run_ok(&[
        "models",
        "list",
        "--json",
        "--db",
        show.database.to_str().unwrap(),
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v.as_array().cloned().unwrap_or_default()
}

fn manifest_paths(model: &serde_json::Value) -> Vec<String> {
    model["manifest"]["shots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["path"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn publishes_train_a_model_retrain_once_and_a_new_version_replaces_the_old() {
    // A quiet period that three publishes in a row fit in on a loaded machine (each writes a
    // WAV and an anim; with the quick config's 800 ms a busy host let one retrain start between
    // them, and the test saw three versions).
    let show = Show::with_config(
        &quick_config("").replace("quiet_period = \"800ms\"", "quiet_period = \"3s\""),
    );
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    let d = DaemonProc::start(&show.config);
    let long = Duration::from_secs(180);
    wait_for("a first model, active", long, Some(&d), || {
        models(&d, "sam").0 == Some(1)
    });

    // Three publishes in a row, within the quiet period: one retrain.
    show.publish("sq010", "sh030", 3, 6.0);
    show.publish("sq010", "sh040", 4, 6.0);
    show.publish("sq010", "sh050", 5, 6.0);
    wait_for("a second model version", long, Some(&d), || {
        models(&d, "sam").1 == Some(2)
    });
    // Give a (wrong) second retrain time to appear.
    std::thread::sleep(Duration::from_secs(3));
    let list = model_list(&show);
    assert_eq!(list.len(), 2, "one retrain for three publishes: {list:#?}");
    let v2 = &list[1];
    assert_eq!(v2["parent_version"], 1, "fine-tuned from the active model");
    assert_eq!(v2["manifest"]["mode"], "incremental");
    assert_eq!(
        v2["manifest"]["engine"], "nets-1",
        "the networks trained it"
    );
    assert_eq!(
        v2["metrics"]["fine_tuned"], true,
        "from v1's weights: {v2:#}"
    );
    assert!(v2["metrics"]["skill"].is_f64(), "a held-out skill: {v2:#}");
    assert_eq!(manifest_paths(v2).len(), 5);
    assert_eq!(models(&d, "sam").0, Some(2), "the gate promoted it");

    // v002 of sh010 supersedes v001.
    let v002 = show.publish("sq010", "sh010", 11, 6.0);
    assert!(v002.ends_with("v002"));
    wait_for("a third model version", long, Some(&d), || {
        models(&d, "sam").1 == Some(3)
    });
    let list = model_list(&show);
    let paths = manifest_paths(&list[2]);
    assert_eq!(paths.len(), 5, "{paths:#?}");
    assert!(
        paths
            .iter()
            .any(|p| p.ends_with("sh010/publish/anim/sam/v002"))
    );
    assert!(
        !paths
            .iter()
            .any(|p| p.ends_with("sh010/publish/anim/sam/v001")),
        "v001 left the training set: {paths:#?}"
    );

    // A restart repeats nothing: no new training, the same versions.
    drop(d);
    let d = DaemonProc::start(&show.config);
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(models(&d, "sam").1, Some(3), "{}", d.log());
}
