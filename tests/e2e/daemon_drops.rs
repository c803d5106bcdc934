//! Drops: a WAV in a shot's audio2rig/in/ becomes a key file; the same WAV again makes no new
//! job; a corrupt WAV gets an error file and the next drop is still keyed; a WAV written slowly
//! is keyed once, after it is complete; SIGTERM stops the daemon cleanly, a training under way
//! included, which runs again at the next start.

use std::io::Write;
use std::time::Duration;

use audio2rig_core::formats::{keys, sha256_bytes};
use audio2rig_tests::daemon::{DaemonProc, Show, models, wait_for};

fn metric(d: &DaemonProc, name: &str) -> f64 {
    let (code, body) = d.get("/metrics");
    assert_eq!(code, 200);
    body.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .unwrap_or_else(|| panic!("no {name} in\n{body}"))
        .trim()
        .parse()
        .unwrap()
}

fn trained_show() -> (Show, DaemonProc) {
    let show = Show::new();
    show.publish("sq010", "sh010", 1, 6.0);
    show.publish("sq010", "sh020", 2, 6.0);
    let d = DaemonProc::start(&show.config);
    wait_for("a first model", Duration::from_secs(180), Some(&d), || {
        models(&d, "sam").0.is_some()
    });
    (show, d)
}

#[test]
fn drops_become_key_files_once_and_bad_ones_error_files() {
    let (show, mut d) = trained_show();
    let long = Duration::from_secs(60);

    // A drop into a shot with a published character.
    let wav = show.drop_wav("sq010", "sh010", "line01", 7, 4.0);
    let out = show.keys_path("sq010", "sh010", "line01");
    wait_for("line01.keys.json", long, Some(&d), || out.exists());
    let k = keys::read(&out).expect("a valid key file");
    assert_eq!(k.character, "sam");
    assert_eq!(k.audio.sha256, sha256_bytes(&std::fs::read(&wav).unwrap()));
    assert!(!k.channels.is_empty(), "the model animates something");
    assert!(
        out.with_file_name("line01.anim").exists(),
        "the Maya export"
    );
    // Keyed from the shot's sound offset (its publish's audio_start_frame), in the units and
    // curve types the character's publishes record, as version 1 with the selection snippet.
    assert_eq!(k.start_frame, 1001);
    assert_eq!(k.units, Some(Default::default()));
    assert_eq!(
        k.curve_type("jaw_ctrl.translateY"),
        audio2rig_core::formats::units::CurveType::Linear
    );
    assert!(!k.curve_types.is_empty());
    assert_eq!(k.result_version, Some(1));
    let v1 = out.with_file_name("line01.v001.keys.json");
    assert_eq!(keys::read(&v1).unwrap(), k);
    assert!(out.with_file_name("line01.v001.anim").exists());
    let mel = std::fs::read_to_string(out.with_file_name("line01.mel")).unwrap();
    assert!(mel.contains("line01.anim"), "{mel}");
    assert_eq!(metric(&d, "audio2rig_drops_enqueued_total"), 1.0);

    // The same WAV dropped again (copied over itself): no new job.
    let bytes = std::fs::read(&wav).unwrap();
    let tmp = show.dir.path().join("again.part");
    std::fs::write(&tmp, &bytes).unwrap();
    std::fs::rename(&tmp, &wav).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        metric(&d, "audio2rig_drops_enqueued_total"),
        1.0,
        "{}",
        d.log()
    );

    // A changed WAV is keyed again.
    show.drop_wav("sq010", "sh010", "line01", 8, 3.0);
    wait_for("line01 keyed again", long, Some(&d), || {
        metric(&d, "audio2rig_drops_enqueued_total") == 2.0
            && keys::read(&out).is_ok_and(|k| k.end_frame - k.start_frame < 3 * 24)
    });
    // As version 2; version 1 is kept, and the API lists the result once.
    let k2 = keys::read(&out).unwrap();
    assert_eq!(k2.result_version, Some(2));
    assert_eq!(
        keys::read(&out.with_file_name("line01.v002.keys.json")).unwrap(),
        k2
    );
    assert_eq!(keys::read(&v1).unwrap(), k);
    let (code, listing) = d.get("/results/sq010/sh010");
    assert_eq!(code, 200, "{listing}");
    let listing: serde_json::Value = serde_json::from_str(&listing).unwrap();
    let names: Vec<&str> = listing["keys"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["line01"], "{listing}");

    // A sidecar's start_frame puts the keys at the sound's offset in a shot with no publish.
    let dir = show.drop_dir("sq010", "sh040");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("offset.json"),
        r#"{"format": "audio2rig-settings", "version": 1, "character": "sam", "start_frame": 2001}"#,
    )
    .unwrap();
    show.drop_wav("sq010", "sh040", "offset", 11, 2.0);
    let offset = show.keys_path("sq010", "sh040", "offset");
    wait_for("offset.keys.json", long, Some(&d), || offset.exists());
    let k = keys::read(&offset).unwrap();
    assert_eq!(k.start_frame, 2001);
    assert_eq!(k.settings.start_frame, Some(2001));
    assert_eq!(k.units, Some(Default::default()), "units from another shot");

    // A corrupt WAV: an error file, and the daemon carries on with the next drop.
    let drops = show.drop_dir("sq010", "sh020");
    std::fs::create_dir_all(&drops).unwrap();
    let mut junk = b"RIFF\x10\x00\x00\x00WAVEfmt ".to_vec();
    junk.extend(std::iter::repeat_n(0x5a, 300));
    std::fs::write(drops.join("broken.wav"), junk).unwrap();
    let err = show.error_path("sq010", "sh020", "broken");
    wait_for("broken.error.json", long, Some(&d), || err.exists());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&err).unwrap()).unwrap();
    assert_eq!(report["format"], "audio2rig-error");
    assert!(
        report["message"].as_str().unwrap().contains("WAV"),
        "{report}"
    );
    assert!(!report["help"].as_str().unwrap().is_empty());
    show.drop_wav("sq010", "sh020", "after", 9, 2.0);
    let after = show.keys_path("sq010", "sh020", "after");
    wait_for("after.keys.json", long, Some(&d), || after.exists());

    // Ambiguity: a shot where two characters are published gets an error file, not a guess.
    show.publish_as("sq010", "sh030", "sam", 3, 4.0);
    show.publish_as("sq010", "sh030", "bob", 4, 4.0);
    std::thread::sleep(Duration::from_secs(1));
    show.drop_wav("sq010", "sh030", "who", 10, 2.0);
    let who = show.error_path("sq010", "sh030", "who");
    wait_for("who.error.json", long, Some(&d), || who.exists());

    // SIGTERM: a clean exit, quickly.
    let status = d.terminate(Duration::from_secs(20));
    assert!(
        status.is_some_and(|s| s.success()),
        "clean exit on SIGTERM: {status:?}\n{}",
        d.log()
    );
}

#[test]
fn a_wav_written_slowly_is_keyed_once_after_it_is_complete() {
    let (show, d) = trained_show();
    let bytes = show.wav_bytes(21, 5.0);
    let dir = show.drop_dir("sq010", "sh010");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("slow.wav");
    // Ten chunks over two seconds (the settle time is 300 ms; a chunk comes every 200 ms).
    let mut file = std::fs::File::create(&path).unwrap();
    for chunk in bytes.chunks(bytes.len().div_ceil(10)) {
        file.write_all(chunk).unwrap();
        file.flush().unwrap();
        std::thread::sleep(Duration::from_millis(200));
    }
    drop(file);
    let out = show.keys_path("sq010", "sh010", "slow");
    wait_for("slow.keys.json", Duration::from_secs(60), Some(&d), || {
        out.exists()
    });
    let k = keys::read(&out).unwrap();
    assert_eq!(
        k.audio.sha256,
        sha256_bytes(&bytes),
        "keyed from the complete file"
    );
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(
        metric(&d, "audio2rig_drops_enqueued_total"),
        1.0,
        "keyed once"
    );
    assert!(!show.error_path("sq010", "sh010", "slow").exists());
}

/// A drop before the character has any model waits (its error file says it is automatic) and is
/// keyed as soon as the first model is active; with regenerate_on_new_model, a new model version
/// keys it again.
#[test]
fn a_drop_waits_for_the_first_model_and_is_regenerated_by_the_next() {
    let config = audio2rig_tests::daemon::quick_config("").replace(
        "[api]",
        "[results]\nregenerate_on_new_model = true\n\n[api]",
    );
    let show = Show::with_config(&config);
    show.publish("sq010", "sh010", 1, 6.0);
    let d = DaemonProc::start(&show.config);
    show.drop_wav("sq010", "sh010", "early", 3, 3.0);
    let err = show.error_path("sq010", "sh010", "early");
    let long = Duration::from_secs(120);
    wait_for("early.error.json (waiting)", long, Some(&d), || {
        err.exists()
    });
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&err).unwrap()).unwrap();
    assert_eq!(report["retry"], "automatic", "{report}");
    let (_, status) = d.get("/status");
    assert!(status.contains("early.wav"), "listed as waiting: {status}");

    // The second shot makes the first model: the drop is keyed, its error file removed.
    show.publish("sq010", "sh020", 2, 6.0);
    let out = show.keys_path("sq010", "sh010", "early");
    wait_for("early.keys.json", long, Some(&d), || out.exists());
    wait_for("the stale error file removed", long, Some(&d), || {
        !err.exists()
    });
    assert_eq!(keys::read(&out).unwrap().model.version, 1);

    // A new model version keys it again.
    show.publish("sq010", "sh030", 3, 6.0);
    wait_for("early keyed with model v2", long, Some(&d), || {
        keys::read(&out).is_ok_and(|k| k.model.version == 2)
    });
}

/// SIGTERM while a training runs: the training stops at its next check and is waited for, the
/// process exits cleanly, and the job runs again at the next start. A training left inside
/// libtorch as the process ended once aborted it on a freed tensor (C++'s static destructors).
#[test]
fn sigterm_while_training_is_a_clean_exit() {
    let rounds = [500u64, 2000];
    for (round, wait_ms) in rounds.into_iter().enumerate() {
        let show = Show::new();
        show.publish("sq010", "sh010", 1, 6.0);
        show.publish("sq010", "sh020", 2, 6.0);
        let mut d = DaemonProc::start(&show.config);
        wait_for(
            "a training started",
            Duration::from_secs(60),
            Some(&d),
            || d.log().contains("training started"),
        );
        std::thread::sleep(Duration::from_millis(wait_ms));
        assert!(
            models(&d, "sam").0.is_none(),
            "round {round}: the training was still running at SIGTERM"
        );
        let status = d.terminate(Duration::from_secs(20));
        let log = d.log();
        assert!(
            status.is_some_and(|s| s.success()),
            "round {round}: clean exit on SIGTERM mid-training: {status:?}\n{log}"
        );
        // The training stopped at its next check and was waited for before the daemon stopped.
        let stopped = log.find("training stopped");
        assert!(
            stopped.is_some_and(|at| log[at..].contains("audio2rig daemon stopped")),
            "round {round}: the training was not waited for\n{log}"
        );
        // The job was handed back, not lost: the next start trains the character.
        if round + 1 == rounds.len() {
            let d = DaemonProc::start(&show.config);
            wait_for(
                "a model after the restart",
                Duration::from_secs(180),
                Some(&d),
                || models(&d, "sam").0.is_some(),
            );
        }
    }
}
