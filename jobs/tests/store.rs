//! The model store (gate, rollback, prune, corrupt blobs) and the shot records.

mod common;

use std::collections::BTreeMap;

use audio2rig_jobs::{
    Db, Error, GateConfig, GateOutcome, ModelState, ModelStore, NewModel, NewShot, ShotChange,
    ShotRef, ShotStatus, Shots, TrainingManifest, ValidationMetrics,
};
use common::fixture;

fn model(skill: f64, bundle: &[u8], parent: Option<u32>) -> NewModel {
    NewModel {
        character: "shirley".into(),
        parent_version: parent,
        bundle: bundle.to_vec(),
        metrics: ValidationMetrics::skill(skill),
        manifest: TrainingManifest {
            shots: vec![ShotRef {
                path: "/show/sq010/sh0100/publish/anim/shirley/v003".into(),
                content_sha256: "ab".repeat(32),
            }],
            other: BTreeMap::from([("seed".into(), serde_json::json!(7))]),
        },
    }
}

async fn store(path: &std::path::Path) -> ModelStore {
    ModelStore::new(
        Db::open(path).await.unwrap(),
        GateConfig {
            skill_tolerance: 0.01,
        },
    )
}

/// Saves and gates a model; the gate's outcome.
async fn train(s: &ModelStore, skill: f64, bundle: &[u8]) -> GateOutcome {
    let parent = s.active("shirley").await.unwrap().map(|m| m.version);
    let info = s.save(model(skill, bundle, parent)).await.unwrap();
    assert_eq!(info.state, ModelState::Candidate);
    s.promote("shirley", info.version).await.unwrap()
}

async fn state(s: &ModelStore, version: u32) -> ModelState {
    s.info("shirley", version).await.unwrap().state
}

#[tokio::test]
async fn the_gate_promotes_within_tolerance_and_keeps_rejects_with_the_reason() {
    let fx = fixture();
    let s = store(&fx.path).await;
    assert!(matches!(
        s.load_active("shirley").await,
        Err(Error::NoActiveModel { .. })
    ));

    assert!(matches!(
        train(&s, 0.50, b"v1").await,
        GateOutcome::Promoted {
            version: 1,
            replaced: None,
            ..
        }
    ));
    // Slightly worse, within the tolerance: promoted.
    assert!(matches!(
        train(&s, 0.495, b"v2").await,
        GateOutcome::Promoted {
            version: 2,
            replaced: Some(1),
            ..
        }
    ));
    // Worse by more than the tolerance: rejected, kept, with the reason.
    let GateOutcome::Rejected { version: 3, reason } = train(&s, 0.40, b"v3").await else {
        panic!("v3 should be rejected");
    };
    assert!(reason.contains("tolerance"), "{reason}");
    let v3 = s.info("shirley", 3).await.unwrap();
    assert_eq!(
        (v3.state, v3.gate_reason.as_deref()),
        (ModelState::Rejected, Some(reason.as_str()))
    );
    assert_eq!(s.load("shirley", 3).await.unwrap().bytes, b"v3");
    // Not a number is never better.
    assert!(matches!(
        train(&s, f64::NAN, b"v4").await,
        GateOutcome::Rejected { version: 4, .. }
    ));

    let active = s.load_active("shirley").await.unwrap();
    assert_eq!(
        (active.info.version, active.bytes.as_slice()),
        (2, &b"v2"[..])
    );
    assert_eq!(active.info.parent_version, Some(1));
    assert_eq!(active.info.manifest.shots.len(), 1);
    assert_eq!(state(&s, 1).await, ModelState::Retired);
    // The active one cannot be promoted again.
    assert!(matches!(
        s.promote("shirley", 2).await,
        Err(Error::InvalidModelTransition { .. })
    ));
    assert!(matches!(
        s.promote("shirley", 99).await,
        Err(Error::ModelNotFound { version: 99, .. })
    ));
}

#[tokio::test]
async fn rollback_to_any_earlier_version() {
    let fx = fixture();
    let s = store(&fx.path).await;
    for (skill, bundle) in [(0.5, b"v1"), (0.6, b"v2"), (0.7, b"v3")] {
        assert!(matches!(
            train(&s, skill, bundle).await,
            GateOutcome::Promoted { .. }
        ));
    }
    // Default: the newest retired version before the active one.
    let back = s.rollback("shirley", None).await.unwrap();
    assert_eq!((back.version, back.state), (2, ModelState::Active));
    assert_eq!(back.gate_reason.as_deref(), Some("rolled back from v3"));
    assert_eq!(state(&s, 3).await, ModelState::Retired);
    // Any earlier version, even though its skill is lower: a person decided.
    assert_eq!(s.rollback("shirley", Some(1)).await.unwrap().version, 1);
    assert_eq!(s.load_active("shirley").await.unwrap().bytes, b"v1");
    // Not forward, not to itself.
    for to in [Some(3), Some(1)] {
        assert!(matches!(
            s.rollback("shirley", to).await,
            Err(Error::InvalidModelTransition { .. })
        ));
    }
    assert!(matches!(
        s.rollback("shirley", None).await,
        Err(Error::InvalidModelTransition { .. })
    ));
    // Forward again only through the gate.
    assert!(matches!(
        s.promote("shirley", 3).await.unwrap(),
        GateOutcome::Promoted { version: 3, .. }
    ));
    let states: Vec<_> = s
        .list(Some("shirley"))
        .await
        .unwrap()
        .iter()
        .map(|m| m.state)
        .collect();
    assert_eq!(
        states,
        [ModelState::Retired, ModelState::Retired, ModelState::Active]
    );
}

#[tokio::test]
async fn prune_keeps_the_newest_k_retired_bundles_and_all_metadata() {
    let fx = fixture();
    let s = store(&fx.path).await;
    for v in 1..=5u8 {
        train(&s, 0.5 + f64::from(v) / 100.0, &vec![v; 100_000]).await;
    }
    let candidate = s.save(model(0.9, b"candidate", Some(5))).await.unwrap();
    assert_eq!(candidate.version, 6);

    assert_eq!(s.prune("shirley", 2).await.unwrap(), [1, 2]);
    assert_eq!(s.prune("shirley", 2).await.unwrap(), Vec::<u32>::new());
    let list = s.list(Some("shirley")).await.unwrap();
    assert_eq!(list.len(), 6, "metadata kept");
    assert!(list[0].pruned_at.is_some() && list[1].pruned_at.is_some());
    assert!(list[2..].iter().all(|m| m.pruned_at.is_none()));
    assert!(matches!(
        s.load("shirley", 1).await,
        Err(Error::BundlePruned { version: 1, .. })
    ));
    assert!(s.rollback("shirley", Some(2)).await.is_err());
    // Active, candidate and the kept retired versions still load.
    for v in [3, 4, 5, 6] {
        s.load("shirley", v).await.unwrap();
    }
    // Default rollback skips pruned versions.
    assert_eq!(s.rollback("shirley", None).await.unwrap().version, 4);
}

#[tokio::test]
async fn a_corrupt_blob_names_its_version_and_the_previous_good_one_stays_usable() {
    let fx = fixture();
    let s = store(&fx.path).await;
    train(&s, 0.5, b"good weights").await;
    train(&s, 0.6, b"new weights").await;

    // Flip a byte of v2's bundle behind the store's back (bit rot, a bad disk, a hand edit).
    let raw = sqlx::SqlitePool::connect_with(
        sqlx::sqlite::SqliteConnectOptions::new().filename(&fx.path),
    )
    .await
    .unwrap();
    sqlx::query(
        "UPDATE model_bundles SET bundle = x'00' || substr(bundle, 2) \
         WHERE model_id = (SELECT id FROM models WHERE character = 'shirley' AND version = 2)",
    )
    .execute(&raw)
    .await
    .unwrap();

    let err = s.load_active("shirley").await.unwrap_err();
    assert!(
        matches!(err, Error::CorruptModel { version: 2, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("shirley v2"), "{err}");
    assert_eq!(s.load("shirley", 1).await.unwrap().bytes, b"good weights");
    assert_eq!(s.rollback("shirley", None).await.unwrap().version, 1);
    assert_eq!(
        s.load_active("shirley").await.unwrap().bytes,
        b"good weights"
    );

    // A corrupt candidate never passes the gate, and the active model is untouched.
    let v3 = s.save(model(0.9, b"candidate", Some(1))).await.unwrap();
    sqlx::query(
        "UPDATE model_bundles SET bundle = x'00' \
         WHERE model_id = (SELECT id FROM models WHERE version = ?)",
    )
    .bind(v3.version)
    .execute(&raw)
    .await
    .unwrap();
    let GateOutcome::Rejected { reason, .. } = s.promote("shirley", v3.version).await.unwrap()
    else {
        panic!("a corrupt candidate was promoted");
    };
    assert!(reason.contains("corrupt"), "{reason}");
    assert_eq!(s.active("shirley").await.unwrap().unwrap().version, 1);
    // Re-promoting the corrupt v2 is rejected too.
    assert!(matches!(
        s.promote("shirley", 2).await.unwrap(),
        GateOutcome::Rejected { .. }
    ));
}

#[tokio::test]
async fn shot_versions_are_recorded_once_and_newer_ones_supersede() {
    let fx = fixture();
    let shots = Shots::new(Db::open(&fx.path).await.unwrap());
    let v = |n: u32, anim: &str| NewShot {
        path: format!("/show/sq010/sh0100/publish/anim/shirley/v{n:03}"),
        character: "shirley".into(),
        seq: "sq010".into(),
        shot: "sh0100".into(),
        publish_version: n,
        files: BTreeMap::from([
            ("anim.json".into(), anim.into()),
            ("audio.wav".into(), "bb".into()),
        ]),
    };
    let (v1, change) = shots.record(&v(1, "aa")).await.unwrap();
    assert_eq!((change, v1.status), (ShotChange::New, ShotStatus::Seen));
    assert_eq!(
        shots.record(&v(1, "aa")).await.unwrap().1,
        ShotChange::Unchanged
    );
    shots
        .set_status(v1.id, ShotStatus::Ingested, None)
        .await
        .unwrap();
    let (again, change) = shots.record(&v(1, "changed")).await.unwrap();
    assert_eq!(
        (change, again.status),
        (ShotChange::ContentChanged, ShotStatus::Seen)
    );
    assert_ne!(again.content_sha256, v1.content_sha256);

    shots.record(&v(2, "cc")).await.unwrap();
    let old = shots.by_path(&v(1, "").path).await.unwrap().unwrap();
    assert_eq!(old.status, ShotStatus::Superseded);
    // Found out of order: an older version is superseded at once.
    shots.record(&v(3, "dd")).await.unwrap();
    let (late, _) = shots.record(&v(0, "ee")).await.unwrap();
    assert_eq!(late.status, ShotStatus::Superseded);
    let current = shots
        .list(Some("shirley"), Some(ShotStatus::Seen))
        .await
        .unwrap();
    assert_eq!(
        current
            .iter()
            .map(|s| s.publish_version)
            .collect::<Vec<_>>(),
        [3]
    );
    assert!(
        shots
            .set_status(999, ShotStatus::Invalid, Some("x"))
            .await
            .is_err()
    );
}
