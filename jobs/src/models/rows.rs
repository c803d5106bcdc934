//! The rows of `models` as read, and a model by version or the active one.

use sqlx::AnyConnection;

use super::{ModelInfo, ModelState};
use crate::db::{to_datetime, to_u32};
use crate::error::{Error, Result};

#[derive(sqlx::FromRow)]
pub(super) struct ModelRow {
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
    pub(super) fn into_info(self) -> Result<(i64, ModelInfo)> {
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

pub(super) async fn get_info(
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

pub(super) async fn get_active(
    conn: &mut AnyConnection,
    character: &str,
) -> Result<Option<(i64, ModelInfo)>> {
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
