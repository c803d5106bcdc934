//! A cast: one model for two characters. Publishes of both members (animated in two clearly
//! different styles) make one training of the cast; a WAV dropped into each member's shot is
//! keyed by that one model with the member as its condition, each in its own style. A broken
//! republish of one member is refused by the gate, member by member.

use std::time::Duration;

use audio2rig_core::formats::keys;
use audio2rig_core::formats::settings::{self, Settings};
use audio2rig_core::synthetic::{ANN, BOB};
use audio2rig_tests::daemon::{DaemonProc, Show, models, quick_config, wait_for};
use audio2rig_tests::run_ok;

/// The gate's tolerance (the quick config's 1.0 lets every candidate through).
const GATE_TOLERANCE: f64 = 0.05;

/// The quick config with the cast `duo` of ann and bob in place of sam, a quiet period long
/// enough for the four publishes to be ingested before it ends (one training, not two), and a
/// gate that refuses a member made worse by more than [`GATE_TOLERANCE`].
fn cast_config() -> String {
    quick_config("")
        .replace(
            "gate_tolerance = 1.0",
            &format!("gate_tolerance = {GATE_TOLERANCE}"),
        )
        .replace(
            "[characters.sam]\nfps = 24.0\n",
            "[characters.duo]\nfps = 24.0\n[characters.duo.cast]\nmembers = [\"ann\", \"bob\"]\n",
        )
        .replace("quiet_period = \"800ms\"", "quiet_period = \"3s\"")
}

fn model_list(show: &Show) -> Vec<serde_json::Value> {
    let db = show.database.to_str().unwrap();
    let out = run_ok(&["models", "list", "--json", "--db", db]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v.as_array().cloned().unwrap_or_default()
}

/// The peak-to-peak range of a key file's jaw keys.
fn jaw_range(k: &keys::KeyFile) -> f64 {
    let jaw = k
        .channels
        .iter()
        .find(|c| c.name == "jaw_ctrl.translateY")
        .expect("the jaw is keyed");
    let (lo, hi) = jaw
        .keys
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), key| {
            (l.min(key.value), h.max(key.value))
        });
    hi - lo
}

#[test]
fn a_cast_trains_once_on_both_members_and_keys_each_in_its_own_style() {
    let show = Show::with_config(&cast_config());
    for (shot, who, seed, style) in [
        ("sh010", "ann", 1, &ANN.1),
        ("sh020", "bob", 2, &BOB.1),
        ("sh030", "ann", 3, &ANN.1),
        ("sh040", "bob", 4, &BOB.1),
    ] {
        show.publish_styled("sq010", shot, who, (seed, 8.0), style);
    }
    let d = DaemonProc::start(&show.config);
    wait_for(
        "the cast's first model, active",
        Duration::from_secs(300),
        Some(&d),
        || models(&d, "duo").0 == Some(1),
    );
    // Give a (wrong) second training time to appear.
    std::thread::sleep(Duration::from_secs(4));
    let list = model_list(&show);
    assert_eq!(list.len(), 1, "one training for the cast: {list:#?}");
    let v1 = &list[0];
    assert_eq!(v1["character"], "duo");
    assert_eq!(v1["manifest"]["shots"].as_array().unwrap().len(), 4);
    // The gate's per-member skills: each member scored on its own held-out take.
    let members = v1["metrics"]["members"].as_object().expect("member skills");
    assert!(
        members.contains_key("ann") && members.contains_key("bob"),
        "{v1:#}"
    );
    let status = run_ok(&["status", "--config", show.config.to_str().unwrap()]);
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.contains("duo") && status.contains("cast of ann, bob"),
        "{status}"
    );
    // Two 8 s shots each: too little, said per member and for the cast, with the figures.
    for who in ["ann", "bob"] {
        let line = format!("warning: {who}: 2 shot(s) with audio, fewer than 3");
        assert!(status.contains(&line), "{line:?} in {status}");
    }
    assert!(
        status.contains("warning: duo: 0.5 minutes of audio"),
        "{status}"
    );
    assert!(!status.contains("warning: duo: 4 shot(s)"), "{status}");

    // The same line dropped into a shot of each member: each keyed for its member.
    let long = Duration::from_secs(120);
    let mut keyed = Vec::new();
    for (shot, who) in [("sh010", "ann"), ("sh020", "bob")] {
        show.drop_wav("sq010", shot, "line", 50, 8.0);
        let out = show.keys_path("sq010", shot, "line");
        wait_for(&format!("{who}'s key file"), long, Some(&d), || {
            out.exists()
        });
        let k = keys::read(&out).expect("a valid key file");
        assert_eq!(k.character, who, "the key file names who speaks");
        assert_eq!(k.model.version, 1);
        keyed.push(k);
    }
    assert_eq!(keyed[0].audio, keyed[1].audio, "the same audio");
    let (ann, bob) = (jaw_range(&keyed[0]), jaw_range(&keyed[1]));
    // The truth's ratio is 1.6 / 0.5 = 3.2; the tiny networks need only show the direction.
    assert!(
        bob > 1.3 * ann,
        "bob's jaw range {bob:.3} against ann's {ann:.3}\n{}",
        d.log()
    );

    // The live preview keys the member it is told speaks, as the drops were keyed; with no name
    // (and no shot to guess from), it asks who speaks.
    let bytes = show.wav_bytes(50, 8.0);
    for (who, dropped) in [("ann", &keyed[0]), ("bob", &keyed[1])] {
        let (code, body) = d.post(&format!("/preview?character={who}"), "audio/wav", &bytes);
        assert_eq!(code, 200, "{body}");
        let k = keys::from_str(&body, "preview").expect("keys");
        assert_eq!(k.character, who);
        let (preview, drop) = (jaw_range(&k), jaw_range(dropped));
        assert!(
            (preview - drop).abs() < 1e-6,
            "{who}: preview jaw range {preview} against the drop's {drop}"
        );
    }
    let (code, body) = d.post("/preview", "audio/wav", &bytes);
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("say which character"), "{body}");
    assert_eq!(model_list(&show).len(), 1, "still one model version");

    // A broken republish of bob's shots (his animation on another take's audio) makes one
    // retrain of the cast; the gate scores each member and refuses the candidate for the member
    // it makes worse, whatever the other does, and v1 keys on.
    for (shot, seed) in [("sh020", 2), ("sh040", 4)] {
        show.publish_with_audio_of("sq010", shot, "bob", (seed, 8.0), &BOB.1, seed + 100);
    }
    wait_for(
        "the cast's second model",
        Duration::from_secs(300),
        Some(&d),
        || models(&d, "duo").1 == Some(2),
    );
    let list = model_list(&show);
    let (v1, v2) = (&list[0], &list[1]);
    assert_eq!(v2["state"], "rejected", "{v2:#}\n{}", d.log());
    let reason = v2["gate_reason"].as_str().unwrap_or_default();
    let skill = |v: &serde_json::Value, who: &str| v["metrics"]["members"][who].as_f64();
    let (before, after) = (
        skill(v1, "bob").unwrap(),
        skill(v2, "bob").unwrap_or(f64::NAN),
    );
    assert!(
        after.is_nan() || after < before - GATE_TOLERANCE,
        "bob's held-out skill {after} against v1's {before}: {v2:#}"
    );
    // The first member (by name) the candidate makes worse is the one the reason names.
    let named = ["ann", "bob"]
        .into_iter()
        .find(|who| {
            let (b, a) = (skill(v1, who).unwrap(), skill(v2, who).unwrap_or(f64::NAN));
            a.is_nan() || a < b - GATE_TOLERANCE
        })
        .unwrap();
    assert!(
        reason.starts_with(&format!("member {named}: skill")),
        "the reason names {named}: {reason:?}"
    );
    assert_eq!(models(&d, "duo").0, Some(1), "v1 stays active");
    show.drop_wav("sq010", "sh020", "line2", 51, 8.0);
    let out = show.keys_path("sq010", "sh020", "line2");
    wait_for("bob's key file after the refusal", long, Some(&d), || {
        out.exists()
    });
    assert_eq!(keys::read(&out).expect("keys").model.version, 1);
}

/// One character's two manners (a cast by manner): the publishes say their manner, one training
/// learns both, and each drop is keyed in the manner its settings name, else in its shot's
/// published manner, else in the default, which the key file notes.
#[test]
fn a_cast_by_manner_keys_each_drop_in_the_manner_it_names() {
    let config = quick_config("")
        .replace(
            "[characters.sam]\nfps = 24.0\n",
            "[characters.sam]\nfps = 24.0\n[characters.sam.cast]\nby = \"manner\"\n\
             members = [\"small\", \"big\"]\ndefault = \"small\"\n",
        )
        .replace("quiet_period = \"800ms\"", "quiet_period = \"3s\"");
    let show = Show::with_config(&config);
    let mut publishes = Vec::new();
    for (shot, manner, seed, style) in [
        ("sh010", "small", 1, &ANN.1),
        ("sh020", "big", 2, &BOB.1),
        ("sh030", "small", 3, &ANN.1),
        ("sh040", "big", 4, &BOB.1),
    ] {
        publishes.push(show.publish_in_manner("sq010", shot, ("sam", manner), (seed, 8.0), style));
    }
    let d = DaemonProc::start(&show.config);
    wait_for(
        "the first model of sam's manners, active",
        Duration::from_secs(300),
        Some(&d),
        || models(&d, "sam").0 == Some(1),
    );
    std::thread::sleep(Duration::from_secs(4));
    let list = model_list(&show);
    assert_eq!(list.len(), 1, "one training: {list:#?}");
    let members = list[0]["metrics"]["members"].as_object().expect("skills");
    assert!(
        members.contains_key("small") && members.contains_key("big"),
        "{:#}",
        list[0]
    );
    // One character's shots: status lists sam's, not a cast's members, and each manner's
    // shots in the model (two of 8 s each).
    let status = run_ok(&["status", "--config", show.config.to_str().unwrap()]);
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.contains("sam") && !status.contains("cast of"),
        "{status}"
    );
    for manner in ["small (default)", "big           "] {
        let line = format!("    {manner} 2 shot(s), 0.3 min of audio in v1");
        assert!(status.contains(&line), "{line:?} in\n{status}");
    }
    // The manners differ in how far the jaw opens, not in which controllers move: no publish's
    // label is doubted (docs/character.md, "Manners").
    assert!(!status.contains("manner doubt"), "{status}");
    // The JSON the Maya publish window reads its manner menu from (`GET /status` alike).
    let json = run_ok(&[
        "status",
        "--json",
        "--config",
        show.config.to_str().unwrap(),
    ]);
    let json: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let sam = (json["models"].as_array().unwrap().iter())
        .find(|m| m["character"] == "sam")
        .expect("sam's models");
    assert_eq!(
        sam["manners"],
        serde_json::json!(["small", "big"]),
        "{sam:#}"
    );

    // The same line: in sh010 (published small) with settings naming the big manner, in sh020
    // (published big) with none, and in sh050 (never published) naming only the character.
    let drop_in = |shot: &str, character: Option<&str>, manner: Option<&str>| {
        if character.is_some() || manner.is_some() {
            std::fs::create_dir_all(show.drop_dir("sq010", shot)).unwrap();
            let settings = Settings {
                character: character.map(Into::into),
                manner: manner.map(Into::into),
                ..Settings::default()
            };
            settings::write(&show.drop_dir("sq010", shot).join("line.json"), &settings).unwrap();
        }
        show.drop_wav("sq010", shot, "line", 50, 8.0);
    };
    let long = Duration::from_secs(120);
    let mut keyed = Vec::new();
    for (shot, character, named, manner) in [
        ("sh010", None, Some("big"), "big"),
        ("sh020", None, None, "big"),
        ("sh050", Some("sam"), None, "small"),
    ] {
        drop_in(shot, character, named);
        let out = show.keys_path("sq010", shot, "line");
        wait_for(&format!("{shot}'s key file"), long, Some(&d), || {
            out.exists()
        });
        let k = keys::read(&out).expect("a valid key file");
        assert_eq!(k.character, "sam");
        // The key file says the manner it was keyed in: the settings', else the shot's
        // publish's, else the default's, which a note points out.
        assert_eq!(k.settings.manner.as_deref(), Some(manner), "{shot}");
        let defaulted = k
            .notes
            .iter()
            .any(|n| n.contains("default manner \"small\""));
        assert_eq!(defaulted, shot == "sh050", "{shot}: {:?}", k.notes);
        keyed.push(k);
    }
    let [named, published, small] = [0, 1, 2].map(|i| jaw_range(&keyed[i]));
    for (what, big) in [("named", named), ("published", published)] {
        assert!(
            big > 1.3 * small,
            "the big manner's jaw range ({what}) {big:.3} against the small one's {small:.3}\n{}",
            d.log()
        );
    }
    assert!(
        d.log().contains("keyed in the cast's default"),
        "the log warns of the default\n{}",
        d.log()
    );
    // A manner the model does not know: an error file that names the ones it does.
    drop_in("sh030", None, Some("tiny"));
    let error = show.error_path("sq010", "sh030", "line");
    wait_for("the unknown manner's error file", long, Some(&d), || {
        error.exists()
    });
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&error).unwrap()).unwrap();
    let message = report["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("manners small, big, not in \"tiny\""),
        "{report:#}"
    );

    // `infer` alike: the manner of the --reference publish (sh020's, big), else the default,
    // which the key file notes and stderr says.
    let bundle = show.dir.path().join("sam.a2r");
    let (db, bundle_arg) = (show.database.to_str().unwrap(), bundle.to_str().unwrap());
    run_ok(&["models", "export", "sam", "--db", db, "-o", bundle_arg]);
    let wav = show.drop_dir("sq010", "sh020").join("line.wav");
    let mut cli = Vec::new();
    for reference in [Some(&publishes[1]), None] {
        let out = show.dir.path().join(format!("cli{}.keys.json", cli.len()));
        let mut args = vec![
            "infer",
            "--model",
            bundle_arg,
            "--wav",
            wav.to_str().unwrap(),
        ];
        args.extend(["-o", out.to_str().unwrap()]);
        if let Some(r) = reference {
            args.extend(["--reference", r.to_str().unwrap()]);
        }
        let stderr = String::from_utf8_lossy(&run_ok(&args).stderr).to_string();
        let k = keys::read(&out).expect("a valid key file");
        let defaulted = reference.is_none();
        assert_eq!(
            k.settings.manner.as_deref(),
            Some(if defaulted { "small" } else { "big" })
        );
        assert_eq!(!k.notes.is_empty(), defaulted, "{:?}", k.notes);
        assert_eq!(
            stderr.contains("note: keyed in the cast's default"),
            defaulted,
            "{stderr}"
        );
        cli.push(k);
    }
    // The same keys as the daemon's for sh020, which start at the shot's sound offset.
    let values = |k: &keys::KeyFile| -> Vec<Vec<(f64, f64)>> {
        let at = |f: f64| f - k.start_frame as f64;
        let keys = |c: &keys::KeyChannel| c.keys.iter().map(|x| (at(x.frame), x.value)).collect();
        k.channels.iter().map(keys).collect()
    };
    assert!(
        values(&cli[0]) == values(&keyed[1]),
        "the CLI keys sh020 as the daemon did"
    );
}
