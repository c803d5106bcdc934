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
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

use sqlx::AnyConnection;
use time::OffsetDateTime;
use tracing::{info, warn};

use crate::db::{Db, Serial, now_ms, to_datetime, to_json};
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

/// Validation metrics on held-out takes (docs/design.md, "Metrics"). The gate reads `skill`; the
/// rest is kept as given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationMetrics {
    /// JSON has no NaN: a diverged training's NaN is stored as null and read back as NaN, so the
    /// gate still sees (and rejects) it.
    #[serde(deserialize_with = "nan_if_null", default = "nan")]
    pub skill: f64,
    #[serde(flatten)]
    pub other: BTreeMap<String, serde_json::Value>,
}

impl ValidationMetrics {
    pub fn skill(skill: f64) -> Self {
        Self {
            skill,
            other: BTreeMap::new(),
        }
    }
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

#[derive(sqlx::FromRow)]
struct ModelRow {
    id: i64,
    character: String,
    version: i64,
    parent_version: Option<i64>,
    sha256: String,
    size_bytes: i64,
    metrics: String,
    manifest: String,
    state: String,
    gate_reason: Option<String>,
    created_at: i64,
    activated_at: Option<i64>,
    pruned_at: Option<i64>,
}

impl ModelRow {
    fn into_info(self) -> Result<(i64, ModelInfo)> {
        let invalid = |detail: String| Error::InvalidRow {
            what: "model",
            detail,
        };
        let name = format!("{} v{}", self.character, self.version);
        let metrics = serde_json::from_str(&self.metrics)
            .map_err(|e| invalid(format!("{name} metrics: {e}")))?;
        let manifest = serde_json::from_str(&self.manifest)
            .map_err(|e| invalid(format!("{name} manifest: {e}")))?;
        Ok((
            self.id,
            ModelInfo {
                character: self.character,
                version: to_u32(self.version),
                parent_version: self.parent_version.map(to_u32),
                sha256: self.sha256,
                size_bytes: u64::try_from(self.size_bytes).unwrap_or(0),
                metrics,
                manifest,
                state: ModelState::parse(&self.state)?,
                gate_reason: self.gate_reason,
                created_at: to_datetime(self.created_at),
                activated_at: self.activated_at.map(to_datetime),
                pruned_at: self.pruned_at.map(to_datetime),
            },
        ))
    }
}

fn to_u32(v: i64) -> u32 {
    u32::try_from(v.max(0)).unwrap_or(u32::MAX)
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Where the bundles' bytes are kept.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum BundleStore {
    /// In the database's `model_bundles` table.
    #[default]
    Database,
    /// In a content-addressed folder (shared storage every host mounts; the path as this host
    /// sees it).
    Folder(PathBuf),
}

impl BundleStore {
    /// A bundle's file in the folder: `<folder>/<sha256[..2]>/<sha256>.a2r`.
    pub fn file(folder: &Path, sha256: &str) -> PathBuf {
        folder
            .join(sha256.get(..2).unwrap_or("00"))
            .join(format!("{sha256}.a2r"))
    }
}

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

    /// The gate: makes `version` active if its skill is no worse than the active model's by more
    /// than the tolerance (or there is no active model). A rejected version is kept, with the
    /// reason; a candidate whose bundle fails its checksum is rejected too.
    pub async fn promote(&self, character: &str, version: u32) -> Result<GateOutcome> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Models).await?;
        let (id, candidate) = get_info(&mut tx, character, version).await?;
        if !matches!(
            candidate.state,
            ModelState::Candidate | ModelState::Rejected | ModelState::Retired
        ) {
            return Err(Error::InvalidModelTransition {
                character: character.to_owned(),
                version,
                action: "promoted",
                reason: format!("it is {}", candidate.state),
            });
        }
        let active = get_active(&mut tx, character).await?;
        let verdict = match self.load_verified(&mut tx, id, candidate.clone()).await {
            Err(e @ (Error::CorruptModel { .. } | Error::BundlePruned { .. })) => {
                Err(e.to_string())
            }
            Err(e) => return Err(e),
            Ok(_) => self.judge(&candidate, active.as_ref().map(|(_, a)| a)),
        };
        let outcome = match verdict {
            Ok(reason) => {
                let retired = active.as_ref().map(|(active_id, _)| *active_id);
                activate(&mut tx, id, retired, &reason, now).await?;
                GateOutcome::Promoted {
                    version,
                    replaced: active.map(|(_, a)| a.version),
                    reason,
                }
            }
            Err(reason) => {
                sqlx::query("UPDATE models SET state = 'rejected', gate_reason = $1 WHERE id = $2")
                    .bind(&reason)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                GateOutcome::Rejected { version, reason }
            }
        };
        tx.commit().await?;
        match &outcome {
            GateOutcome::Promoted { reason, .. } => {
                info!(character, version, reason, "model promoted")
            }
            GateOutcome::Rejected { reason, .. } => {
                warn!(character, version, reason, "model rejected by the gate")
            }
        }
        Ok(outcome)
    }

    /// Ok(why it passes) or Err(why it does not).
    fn judge(&self, candidate: &ModelInfo, active: Option<&ModelInfo>) -> Result<String, String> {
        let skill = candidate.metrics.skill;
        if !skill.is_finite() {
            return Err(format!("its validation skill is {skill}, not a number"));
        }
        let Some(active) = active else {
            return Ok(format!("first active model (skill {skill:.4})"));
        };
        let tolerance = self.gate.skill_tolerance;
        let floor = active.metrics.skill - tolerance;
        if skill >= floor || !active.metrics.skill.is_finite() {
            Ok(format!(
                "skill {skill:.4} vs active v{} {:.4} (tolerance {tolerance})",
                active.version, active.metrics.skill
            ))
        } else {
            Err(format!(
                "skill {skill:.4} is worse than active v{}'s {:.4} by more than the tolerance {tolerance}",
                active.version, active.metrics.skill
            ))
        }
    }

    /// Makes an earlier version active again, without the gate. `to`: that version, or by
    /// default the newest retired version before the active one. Its bundle is verified first.
    pub async fn rollback(&self, character: &str, to: Option<u32>) -> Result<ModelInfo> {
        let now = now_ms();
        let mut tx = self.db.begin(Serial::Models).await?;
        let active = get_active(&mut tx, character).await?;
        let target = match to {
            Some(v) => v,
            None => {
                let below = active
                    .as_ref()
                    .map_or(i64::MAX, |(_, a)| i64::from(a.version));
                let v: Option<i64> = sqlx::query_scalar(
                    "SELECT MAX(version) FROM models \
                     WHERE character = $1 AND state = 'retired' AND version < $2 \
                       AND pruned_at IS NULL",
                )
                .bind(character)
                .bind(below)
                .fetch_one(&mut *tx)
                .await?;
                v.map(to_u32).ok_or_else(|| Error::InvalidModelTransition {
                    character: character.to_owned(),
                    version: active.as_ref().map_or(0, |(_, a)| a.version),
                    action: "rolled back",
                    reason: "there is no earlier retired version with a bundle".into(),
                })?
            }
        };
        let (id, info) = get_info(&mut tx, character, target).await?;
        let refuse = |reason: String| Error::InvalidModelTransition {
            character: character.to_owned(),
            version: target,
            action: "rolled back to",
            reason,
        };
        if let Some((_, a)) = &active {
            if a.version == target {
                return Err(refuse("it is already active".into()));
            }
            if target > a.version {
                return Err(refuse(format!(
                    "it is newer than the active v{}; promote it through the gate instead",
                    a.version
                )));
            }
        }
        self.load_verified(&mut tx, id, info).await?;
        let reason = match &active {
            Some((_, a)) => format!("rolled back from v{}", a.version),
            None => "rolled back to".to_owned(),
        };
        let retired = active.as_ref().map(|(active_id, _)| *active_id);
        activate(&mut tx, id, retired, &reason, now).await?;
        let info = get_info(&mut tx, character, target).await?.1;
        tx.commit().await?;
        info!(character, version = target, reason, "model rolled back");
        Ok(info)
    }

    /// Deletes the bundles of retired versions beyond the newest `keep` (and likewise of rejected
    /// ones), keeping their metadata. Active and candidate versions are never touched. Returns
    /// the pruned versions. A folder's file goes only when no unpruned version shares it.
    pub async fn prune(&self, character: &str, keep: usize) -> Result<Vec<u32>> {
        let now = now_ms();
        let keep = i64::try_from(keep).unwrap_or(i64::MAX);
        let mut tx = self.db.begin(Serial::Models).await?;
        let mut pruned: Vec<(i64, i64, String)> = Vec::new();
        for state in ["retired", "rejected"] {
            let rows: Vec<(i64, i64, String)> = sqlx::query_as(
                "SELECT id, version, sha256 FROM models \
                 WHERE character = $1 AND state = $2 AND pruned_at IS NULL \
                 ORDER BY version DESC LIMIT $3 OFFSET $4",
            )
            .bind(character)
            .bind(state)
            .bind(i64::MAX)
            .bind(keep)
            .fetch_all(&mut *tx)
            .await?;
            pruned.extend(rows);
        }
        for (id, _, _) in &pruned {
            sqlx::query("DELETE FROM model_bundles WHERE model_id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("UPDATE models SET pruned_at = $1 WHERE id = $2")
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        let mut unreferenced = Vec::new();
        if let BundleStore::Folder(folder) = &self.bundles {
            for (_, _, sha) in &pruned {
                let users: i64 = sqlx::query_scalar(
                    "SELECT COUNT(*) FROM models WHERE sha256 = $1 AND pruned_at IS NULL",
                )
                .bind(sha)
                .fetch_one(&mut *tx)
                .await?;
                if users == 0 {
                    unreferenced.push(BundleStore::file(folder, sha));
                }
            }
        }
        tx.commit().await?;
        for file in unreferenced {
            if let Err(e) = std::fs::remove_file(&file)
                && e.kind() != std::io::ErrorKind::NotFound
            {
                warn!(file = %file.display(), "cannot remove a pruned bundle: {e}");
            }
        }
        if !pruned.is_empty() {
            self.db.reclaim_space().await?;
        }
        let mut versions: Vec<u32> = pruned.into_iter().map(|(_, v, _)| to_u32(v)).collect();
        versions.sort_unstable();
        info!(character, ?versions, "pruned model bundles");
        Ok(versions)
    }

    /// A bundle's bytes (from the database, else the folder), checked against its sha256.
    async fn load_verified(
        &self,
        conn: &mut AnyConnection,
        id: i64,
        info: ModelInfo,
    ) -> Result<ModelBundle> {
        let pruned = || Error::BundlePruned {
            character: info.character.clone(),
            version: info.version,
        };
        // SQLite would hand back a damaged value stored as text as TEXT: read it as bytes, so
        // that it fails its checksum instead of failing to decode.
        let bytes: Option<Vec<u8>> = sqlx::query_scalar(self.db.pick(&[
            "SELECT CAST(bundle AS BLOB) FROM model_bundles WHERE model_id = $1",
            "SELECT bundle FROM model_bundles WHERE model_id = $1",
        ]))
        .bind(id)
        .fetch_optional(&mut *conn)
        .await?;
        let bytes = match (bytes, &self.bundles) {
            (Some(b), _) => b,
            (None, _) if info.pruned_at.is_some() => return Err(pruned()),
            (None, BundleStore::Folder(folder)) => {
                let file = BundleStore::file(folder, &info.sha256);
                std::fs::read(&file).map_err(|source| Error::BundleFile {
                    character: info.character.clone(),
                    version: info.version,
                    path: file,
                    source,
                })?
            }
            (None, BundleStore::Database) => {
                return Err(Error::BundleElsewhere {
                    character: info.character.clone(),
                    version: info.version,
                });
            }
        };
        let actual = sha256_hex(&bytes);
        if actual != info.sha256 {
            return Err(Error::CorruptModel {
                character: info.character,
                version: info.version,
                expected: info.sha256,
                actual,
            });
        }
        Ok(ModelBundle { info, bytes })
    }
}

/// Writes a bundle into the folder under its sha256: a temp file beside, synced, renamed (the
/// same content twice is one file).
fn write_bundle_file(folder: &Path, sha256: &str, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let file = BundleStore::file(folder, sha256);
    let io = |source| Error::BundleFile {
        character: String::new(),
        version: 0,
        path: file.clone(),
        source,
    };
    if file.is_file() && std::fs::read(&file).is_ok_and(|b| sha256_hex(&b) == sha256) {
        return Ok(());
    }
    let dir = file.parent().unwrap_or(folder);
    std::fs::create_dir_all(dir).map_err(io)?;
    let tmp = dir.join(format!(".{sha256}.{}.tmp", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(io)?;
    std::fs::rename(&tmp, &file).map_err(io)?;
    Ok(())
}

/// Makes model `id` the active one for `reason`, retiring `retired` (the active one, if any).
async fn activate(
    conn: &mut AnyConnection,
    id: i64,
    retired: Option<i64>,
    reason: &str,
    now: i64,
) -> Result<()> {
    if let Some(retired) = retired {
        sqlx::query("UPDATE models SET state = 'retired' WHERE id = $1")
            .bind(retired)
            .execute(&mut *conn)
            .await?;
    }
    sqlx::query(
        "UPDATE models SET state = 'active', activated_at = $1, gate_reason = $2 WHERE id = $3",
    )
    .bind(now)
    .bind(reason)
    .bind(id)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

async fn get_info(
    conn: &mut AnyConnection,
    character: &str,
    version: u32,
) -> Result<(i64, ModelInfo)> {
    let row: Option<ModelRow> = sqlx::query_as(concat!(
        "SELECT ",
        model_columns!(),
        " FROM models WHERE character = $1 AND version = $2"
    ))
    .bind(character)
    .bind(i64::from(version))
    .fetch_optional(&mut *conn)
    .await?;
    row.ok_or_else(|| Error::ModelNotFound {
        character: character.to_owned(),
        version,
    })?
    .into_info()
}

async fn get_active(conn: &mut AnyConnection, character: &str) -> Result<Option<(i64, ModelInfo)>> {
    let row: Option<ModelRow> = sqlx::query_as(concat!(
        "SELECT ",
        model_columns!(),
        " FROM models WHERE character = $1 AND state = 'active'"
    ))
    .bind(character)
    .fetch_optional(&mut *conn)
    .await?;
    row.map(ModelRow::into_info).transpose()
}
