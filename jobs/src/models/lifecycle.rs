//! A version's life: promotion through the gate, rollback, pruning.

use sqlx::AnyConnection;
use tracing::{info, warn};

use super::rows::{get_active, get_info};
use super::{BundleStore, GateOutcome, ModelInfo, ModelState, ModelStore};
use crate::db::{Serial, now_ms, to_u32};
use crate::error::{Error, Result};

impl ModelStore {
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
        if let Some(worse) = member_regression(&candidate.metrics, active, tolerance) {
            return Err(worse);
        }
        if skill >= floor || !active.metrics.skill.is_finite() {
            Ok(format!(
                "skill {skill:.4} vs active v{} {:.4} (tolerance {tolerance}){}",
                active.version,
                active.metrics.skill,
                members_compared(&candidate.metrics, &active.metrics)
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
}

/// A cast's gate: the first member (by name) whose skill on its own held-out takes is worse than
/// the active model's by more than the tolerance, said with both skills and the drop. A member
/// either model has no score for is not compared (it had no held-out take); one the active model
/// scores and the candidate scores NaN is worse.
fn member_regression(
    candidate: &super::ValidationMetrics,
    active: &ModelInfo,
    tolerance: f64,
) -> Option<String> {
    candidate.members.iter().find_map(|(member, &skill)| {
        let before = *active.metrics.members.get(member)?;
        // NaN (a diverged member) is worse too.
        let worse = before.is_finite() && (skill.is_nan() || skill < before - tolerance);
        worse.then(|| {
            format!(
                "member {member}: skill {skill:.4} is worse than active v{}'s {before:.4} by \
                 {:.4}, more than the tolerance {tolerance}",
                active.version,
                before - skill
            )
        })
    })
}

/// The members' skills beside the active model's, for a promotion's reason (empty for a
/// character alone).
fn members_compared(
    candidate: &super::ValidationMetrics,
    active: &super::ValidationMetrics,
) -> String {
    let each: Vec<String> = candidate
        .members
        .iter()
        .map(|(m, s)| match active.members.get(m) {
            Some(a) => format!("{m} {s:.4} vs {a:.4}"),
            None => format!("{m} {s:.4}"),
        })
        .collect();
    if each.is_empty() {
        String::new()
    } else {
        format!("; members: {}", each.join(", "))
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{TrainingManifest, ValidationMetrics};

    fn info(version: u32, skill: f64, members: &[(&str, f64)]) -> ModelInfo {
        ModelInfo {
            character: "duo".into(),
            version,
            parent_version: None,
            sha256: String::new(),
            size_bytes: 0,
            metrics: ValidationMetrics {
                members: members.iter().map(|(m, s)| (m.to_string(), *s)).collect(),
                ..ValidationMetrics::skill(skill)
            },
            manifest: TrainingManifest::default(),
            state: ModelState::Candidate,
            gate_reason: None,
            created_at: time::OffsetDateTime::UNIX_EPOCH,
            activated_at: None,
            pruned_at: None,
        }
    }

    /// A cast's candidate whose mean is better but that makes one member worse is refused,
    /// naming the member and by how much; within the tolerance it passes.
    #[test]
    fn a_cast_member_made_worse_refuses_the_candidate() {
        let active = info(1, 0.50, &[("ann", 0.60), ("bob", 0.40)]);
        let better_mean = info(2, 0.60, &[("ann", 0.90), ("bob", 0.30)]);
        let why = member_regression(&better_mean.metrics, &active, 0.01).unwrap();
        assert!(
            why.contains("member bob") && why.contains("0.1000"),
            "{why}"
        );
        assert!(member_regression(&better_mean.metrics, &active, 0.2).is_none());
        let diverged = info(2, 0.60, &[("ann", f64::NAN), ("bob", 0.5)]);
        assert!(
            member_regression(&diverged.metrics, &active, 0.01).is_some_and(|w| w.contains("ann"))
        );
        // A member the active model has no score for, and a character alone: nothing compared.
        let newcomer = info(2, 0.60, &[("cy", 0.1)]);
        assert!(member_regression(&newcomer.metrics, &active, 0.01).is_none());
        assert!(member_regression(&info(2, 0.1, &[]).metrics, &info(1, 0.5, &[]), 0.01).is_none());
        assert_eq!(
            members_compared(&better_mean.metrics, &active.metrics),
            "; members: ann 0.9000 vs 0.6000, bob 0.3000 vs 0.4000"
        );
        // JSON has no NaN: a member's null reads back as NaN.
        let read: ValidationMetrics =
            serde_json::from_str(r#"{"skill": 0.5, "members": {"ann": null, "bob": 0.4}}"#)
                .unwrap();
        assert!(read.members["ann"].is_nan() && read.members["bob"] == 0.4);
        assert!(read.other.is_empty());
    }
}
