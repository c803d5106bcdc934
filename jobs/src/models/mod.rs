//! The model store: every model version of every character, its bundle (opaque bytes, built by
//! the learning core), sha256, validation metrics and training manifest, and which one is active.
//!
//! A candidate becomes active only through the gate; rollbacks bypass it (a person decided).
//! Every load checks the sha256, so a corrupt blob is an error naming its version and never
//! reaches inference, and the version before it stays loadable.
//!
//! The bundles live in the database (`model_bundles`), or in a content-addressed folder on
//! shared storage ([`BundleStore::Folder`]: `<folder>/<sha256[..2]>/<sha256>.a2r`, written to a
//! temp file, synced and renamed), which keeps large blobs out of the database; the metadata is
//! in the database either way, and the sha256 is checked on every load either way.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use time::OffsetDateTime;
use tracing::info;

use crate::db::{Db, Serial, now_ms, to_json, to_u32};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelState {
    /// Trained, not yet through the gate.
    Candidate,
    /// The one inference uses (at most one per character).
    Active,
    /// Was active; kept for rollback until pruned.
    Retired,
    /// Failed the gate; kept with the reason.
    Rejected,
}

impl ModelState {
    pub fn as_str(self) -> &'static str {
        match self {
            ModelState::Candidate => "candidate",
            ModelState::Active => "active",
            ModelState::Retired => "retired",
            ModelState::Rejected => "rejected",
        }
    }

    fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "candidate" => ModelState::Candidate,
            "active" => ModelState::Active,
            "retired" => ModelState::Retired,
            "rejected" => ModelState::Rejected,
            other => {
                return Err(Error::InvalidRow {
                    what: "model",
                    detail: format!("unknown state {other:?}"),
                });
            }
        })
    }
}

impl std::fmt::Display for ModelState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Validation metrics on held-out takes (docs/design.md, "Metrics"). The gate reads `skill`, and
/// a cast's `members`; the rest is kept as given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationMetrics {
    /// JSON has no NaN: a diverged training's NaN is stored as null and read back as NaN, so the
    /// gate still sees (and rejects) it.
    #[serde(deserialize_with = "nan_if_null", default = "nan")]
    pub skill: f64,
    /// A cast's model: each member's skill on its own held-out takes (a member with none is
    /// absent). The gate refuses a candidate that makes any member worse than the tolerance,
    /// whatever the mean does. Empty for a character alone.
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "nan_if_null_map"
    )]
    pub members: BTreeMap<String, f64>,
    #[serde(flatten)]
    pub other: BTreeMap<String, serde_json::Value>,
}

impl ValidationMetrics {
    pub fn skill(skill: f64) -> Self {
        Self {
            skill,
            members: BTreeMap::new(),
            other: BTreeMap::new(),
        }
    }
}

fn nan_if_null_map<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<BTreeMap<String, f64>, D::Error> {
    let map = BTreeMap::<String, Option<f64>>::deserialize(d)?;
    Ok(map
        .into_iter()
        .map(|(k, v)| (k, v.unwrap_or(f64::NAN)))
        .collect())
}

fn nan() -> f64 {
    f64::NAN
}

fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A shot version a model learned from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShotRef {
    pub path: String,
    pub content_sha256: String,
}

/// What a model was trained on: enough to tell whether new data has arrived since, and to
/// reproduce it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingManifest {
    pub shots: Vec<ShotRef>,
    /// Anything else the trainer records (seed, epochs, core version...).
    #[serde(flatten)]
    pub other: BTreeMap<String, serde_json::Value>,
}

/// A model to save.
#[derive(Debug, Clone)]
pub struct NewModel {
    pub character: String,
    /// The version it was fine-tuned from (incremental retraining), if any.
    pub parent_version: Option<u32>,
    pub bundle: Vec<u8>,
    pub metrics: ValidationMetrics,
    pub manifest: TrainingManifest,
}

/// A model version's metadata (never the bundle).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelInfo {
    pub character: String,
    pub version: u32,
    pub parent_version: Option<u32>,
    pub sha256: String,
    pub size_bytes: u64,
    pub metrics: ValidationMetrics,
    pub manifest: TrainingManifest,
    pub state: ModelState,
    /// Why the gate passed or rejected it, or that it was rolled back to.
    pub gate_reason: Option<String>,
    #[serde(with = "time::serde::rfc3339")]
    pub created_at: OffsetDateTime,
    #[serde(with = "time::serde::rfc3339::option")]
    pub activated_at: Option<OffsetDateTime>,
    /// When its bundle was deleted by `prune` (the metadata stays).
    #[serde(with = "time::serde::rfc3339::option")]
    pub pruned_at: Option<OffsetDateTime>,
}

/// A verified bundle and its metadata.
#[derive(Debug, Clone)]
pub struct ModelBundle {
    pub info: ModelInfo,
    pub bytes: Vec<u8>,
}

#[derive(Debug, Clone, Copy)]
pub struct GateConfig {
    /// How much lower a candidate's skill may be than the active model's and still pass: skill
    /// on a small held-out set is noisy, and refusing every model that is 0.001 worse would stall
    /// retraining.
    pub skill_tolerance: f64,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            skill_tolerance: 0.01,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum GateOutcome {
    Promoted {
        version: u32,
        /// The version it replaced, now retired.
        replaced: Option<u32>,
        reason: String,
    },
    Rejected {
        version: u32,
        reason: String,
    },
}

macro_rules! model_columns {
    () => {
        "character, version, parent_version, sha256, size_bytes, metrics, manifest, state, \
         gate_reason, created_at, activated_at, pruned_at, id"
    };
}

mod bundles;
mod lifecycle;
mod rows;

use bundles::write_bundle_file;
pub use bundles::{BundleStore, sha256_hex};
use rows::{ModelRow, get_active, get_info};

/// The model store. Cheap to clone.
#[derive(Debug, Clone)]
pub struct ModelStore {
    db: Db,
    gate: GateConfig,
    bundles: BundleStore,
}

impl ModelStore {
    pub fn new(db: Db, gate: GateConfig) -> Self {
        Self::with_bundles(db, gate, BundleStore::Database)
    }

    /// A store whose new bundles go to `bundles` (those already in the database stay readable).
    pub fn with_bundles(db: Db, gate: GateConfig, bundles: BundleStore) -> Self {
        Self { db, gate, bundles }
    }

    pub fn bundle_store(&self) -> &BundleStore {
        &self.bundles
    }

    /// The active version of every character, in one query (hosts poll it to find models
    /// another host activated).
    pub async fn active_versions(&self) -> Result<BTreeMap<String, u32>> {
        let rows: Vec<(String, i64)> =
            sqlx::query_as("SELECT character, version FROM models WHERE state = 'active'")
                .fetch_all(self.db.reader())
                .await?;
        Ok(rows.into_iter().map(|(c, v)| (c, to_u32(v))).collect())
    }

    /// Saves a bundle as the character's next version, a candidate.
    pub async fn save(&self, model: NewModel) -> Result<ModelInfo> {
        if model.character.trim().is_empty() {
            return Err(Error::InvalidArgument("a model needs a character".into()));
        }
        let metrics = to_json("model metrics", &model.metrics)?;
        let manifest = to_json("training manifest", &model.manifest)?;
        let sha256 = sha256_hex(&model.bundle);
        let size = i64::try_from(model.bundle.len()).unwrap_or(i64::MAX);
        let now = now_ms();
        // Written before the row that names it: a crash in between leaves an unreferenced file,
        // never a row without its bundle.
        if let BundleStore::Folder(folder) = &self.bundles {
            write_bundle_file(folder, &sha256, &model.bundle)?;
        }
        let mut tx = self.db.begin(Serial::Models).await?;
        let version: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(version), 0) + 1 FROM models WHERE character = $1",
        )
        .bind(&model.character)
        .fetch_one(&mut *tx)
        .await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO models (character, version, parent_version, sha256, size_bytes, metrics, \
                 manifest, state, created_at) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, 'candidate', $8) RETURNING id",
        )
        .bind(&model.character)
        .bind(version)
        .bind(model.parent_version.map(i64::from))
        .bind(&sha256)
        .bind(size)
        .bind(metrics)
        .bind(manifest)
        .bind(now)
        .fetch_one(&mut *tx)
        .await?;
        if self.bundles == BundleStore::Database {
            sqlx::query("INSERT INTO model_bundles (model_id, bundle) VALUES ($1, $2)")
                .bind(id)
                .bind(&model.bundle)
                .execute(&mut *tx)
                .await?;
        }
        let info = get_info(&mut tx, &model.character, to_u32(version))
            .await?
            .1;
        tx.commit().await?;
        info!(character = %info.character, version = info.version, size, "saved a candidate model");
        Ok(info)
    }

    /// All versions (of one character, or all), oldest first.
    pub async fn list(&self, character: Option<&str>) -> Result<Vec<ModelInfo>> {
        let rows: Vec<ModelRow> = sqlx::query_as(concat!(
            "SELECT ",
            model_columns!(),
            " FROM models WHERE ($1 IS NULL OR character = $1) ORDER BY character, version"
        ))
        .bind(character)
        .fetch_all(self.db.reader())
        .await?;
        rows.into_iter()
            .map(|r| r.into_info().map(|(_, info)| info))
            .collect()
    }

    pub async fn info(&self, character: &str, version: u32) -> Result<ModelInfo> {
        let mut conn = self.db.reader().acquire().await?;
        Ok(get_info(&mut conn, character, version).await?.1)
    }

    pub async fn active(&self, character: &str) -> Result<Option<ModelInfo>> {
        let mut conn = self.db.reader().acquire().await?;
        Ok(get_active(&mut conn, character)
            .await?
            .map(|(_, info)| info))
    }

    /// The active model's bundle, verified.
    pub async fn load_active(&self, character: &str) -> Result<ModelBundle> {
        let mut conn = self.db.reader().acquire().await?;
        let (id, info) =
            get_active(&mut conn, character)
                .await?
                .ok_or_else(|| Error::NoActiveModel {
                    character: character.to_owned(),
                })?;
        self.load_verified(&mut conn, id, info).await
    }

    /// One version's bundle, verified.
    pub async fn load(&self, character: &str, version: u32) -> Result<ModelBundle> {
        let mut conn = self.db.reader().acquire().await?;
        let (id, info) = get_info(&mut conn, character, version).await?;
        self.load_verified(&mut conn, id, info).await
    }
}
