//! What the database commands (`audio2rig jobs ...`, `audio2rig models ...`, `audio2rig db ...`)
//! share: the `--db`/`--json` options, their runtime, and the table printer.

use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use audio2rig_jobs::{Db, DbOptions};
use time::OffsetDateTime;

/// The environment variable naming the database when `--db` is not given.
pub const DB_ENV: &str = "AUDIO2RIG_DB";
/// The database in the current folder when neither `--db` nor the variable is set: the daemon's
/// default name, so that the commands run beside a daemon's config find its database.
pub const DEFAULT_DB: &str = "audio2rig.db";

/// Options shared by the database commands.
#[derive(Debug, clap::Args)]
pub struct DbArgs {
    /// The daemon's database: a SQLite file or a postgres:// URL [default: $AUDIO2RIG_DB, else
    /// ./audio2rig.db, the daemon's default beside its config].
    #[arg(long, global = true, value_name = "PATH")]
    db: Option<PathBuf>,
    /// Print JSON for scripts instead of a table.
    #[arg(long, global = true)]
    pub(super) json: bool,
}

impl DbArgs {
    pub fn path(&self) -> PathBuf {
        self.db
            .clone()
            .or_else(|| std::env::var_os(DB_ENV).map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from(DEFAULT_DB))
    }

    /// Opens an existing database (a mistyped path must not create an empty one).
    pub(super) async fn open(&self) -> anyhow::Result<Db> {
        let path = self.path();
        // A postgres:// URL is a server; anything else a file, which must exist.
        let location = audio2rig_jobs::Location::from(&path);
        if location.file().is_some_and(|f| !f.exists()) {
            anyhow::bail!(
                "no database at {} (pass --db or set {DB_ENV})",
                path.display()
            );
        }
        let options = DbOptions {
            create_if_missing: false,
            readers: 1,
            ..DbOptions::default()
        };
        Ok(Db::open_with(location, options).await?)
    }
}

/// Runs a database command on a small runtime of its own.
pub(super) fn block_on<F: Future>(future: F) -> anyhow::Result<F::Output> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    Ok(rt.block_on(future))
}

pub(super) fn print_json<T: serde::Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}

/// `2026-12-12 16:17:14Z`: sortable, and short enough for a table.
pub(super) fn when(t: OffsetDateTime) -> String {
    let t = t.to_offset(time::UtcOffset::UTC);
    format!(
        "{:04}-{:02}-{:02} {:02}:{:02}:{:02}Z",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second()
    )
}

pub(super) fn when_opt(t: Option<OffsetDateTime>) -> String {
    t.map(when).unwrap_or_else(|| "-".into())
}

/// Keeps a cell on one line and at most `max` characters.
pub(super) fn clip(s: &str, max: usize) -> String {
    let one_line = s.split_whitespace().collect::<Vec<_>>().join(" ");
    if one_line.chars().count() <= max {
        one_line
    } else {
        let mut out: String = one_line.chars().take(max.saturating_sub(1)).collect();
        out.push('…');
        out
    }
}

/// A column-aligned text table.
pub(super) struct Table {
    headers: Vec<&'static str>,
    /// Columns aligned right (numbers).
    right: Vec<bool>,
    rows: Vec<Vec<String>>,
}

impl Table {
    pub(super) fn new(headers: &[&'static str]) -> Self {
        Self {
            headers: headers.to_vec(),
            right: vec![false; headers.len()],
            rows: Vec::new(),
        }
    }

    pub(super) fn right(mut self, columns: &[usize]) -> Self {
        for &c in columns {
            if let Some(r) = self.right.get_mut(c) {
                *r = true;
            }
        }
        self
    }

    pub(super) fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    pub(super) fn render(&self) -> String {
        let width = |i: usize| {
            self.rows
                .iter()
                .filter_map(|r| r.get(i))
                .map(|c| c.chars().count())
                .chain([self.headers[i].len()])
                .max()
                .unwrap_or(0)
        };
        let widths: Vec<usize> = (0..self.headers.len()).map(width).collect();
        let line = |cells: &mut dyn Iterator<Item = &str>| {
            let mut out = String::new();
            for (i, cell) in cells.enumerate() {
                let pad = widths[i].saturating_sub(cell.chars().count());
                let last = i + 1 == widths.len();
                if self.right[i] {
                    out.push_str(&" ".repeat(pad));
                    out.push_str(cell);
                } else {
                    out.push_str(cell);
                    if !last {
                        out.push_str(&" ".repeat(pad));
                    }
                }
                if !last {
                    out.push_str("  ");
                }
            }
            out.truncate(out.trim_end().len());
            out.push('\n');
            out
        };
        let mut out = line(&mut self.headers.iter().copied());
        for row in &self.rows {
            out.push_str(&line(&mut row.iter().map(String::as_str)));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_align_columns() {
        let mut t = Table::new(&["ID", "STATE", "ERROR"]).right(&[0]);
        t.row(vec!["7".into(), "dead".into(), "disk full".into()]);
        t.row(vec!["1234".into(), "succeeded".into(), String::new()]);
        assert_eq!(
            t.render(),
            "  ID  STATE      ERROR\n   7  dead       disk full\n1234  succeeded\n"
        );
    }

    #[test]
    fn cells_are_clipped_to_one_line() {
        assert_eq!(clip("a\nb   c", 10), "a b c");
        assert_eq!(clip("abcdefghijkl", 5), "abcd…");
    }

    #[test]
    fn times_are_utc() {
        let t = OffsetDateTime::from_unix_timestamp(1_765_555_034).unwrap();
        assert_eq!(when(t), "2025-12-12 15:57:14Z");
    }
}

/// The commands against a real database file, end to end through clap.
#[cfg(test)]
mod end_to_end {
    use audio2rig_jobs::{
        GateConfig, JobKind, ModelStore, NewJob, NewModel, Queue, QueueConfig, TrainingManifest,
        ValidationMetrics,
    };
    use clap::Parser;

    #[derive(Parser)]
    enum Top {
        Jobs(crate::commands::jobs::JobsArgs),
        Models(crate::commands::models::ModelsArgs),
    }

    fn run(args: &[&str]) -> anyhow::Result<()> {
        match Top::try_parse_from(args)? {
            Top::Jobs(a) => crate::commands::jobs::run(a),
            Top::Models(a) => crate::commands::models::run(a),
        }
    }

    #[test]
    fn every_command_runs_on_a_real_database() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("a.sqlite");
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let db = audio2rig_jobs::Db::open(&db).await.unwrap();
            let q = Queue::new(db.clone(), QueueConfig::default());
            q.enqueue(NewJob::new(
                JobKind::INFER,
                serde_json::json!({"wav": "a.wav"}),
            ))
            .await
            .unwrap();
            let lease = q.claim("w", &[]).await.unwrap().unwrap();
            q.fail(&lease, "disk full", false).await.unwrap();
            let store = ModelStore::new(db.clone(), GateConfig::default());
            for skill in [0.5, 0.6] {
                store
                    .save(NewModel {
                        character: "shirley".into(),
                        parent_version: None,
                        bundle: vec![1, 2, 3],
                        metrics: ValidationMetrics::skill(skill),
                        manifest: TrainingManifest::default(),
                    })
                    .await
                    .unwrap();
            }
            db.close().await;
        });
        let db = db.to_str().unwrap();
        let out = dir.path().join("bundle.bin");
        let out = out.to_str().unwrap();
        for args in [
            &["x", "jobs", "list", "--db", db][..],
            &["x", "jobs", "list", "--db", db, "--state", "dead", "--json"],
            &["x", "jobs", "show", "1", "--db", db],
            &["x", "jobs", "retry", "1", "--db", db],
            &["x", "jobs", "cancel", "1", "--db", db, "--json"],
            &["x", "models", "activate", "shirley", "1", "--db", db],
            &["x", "models", "activate", "shirley", "2", "--db", db],
            &["x", "models", "list", "--db", db],
            &["x", "models", "show", "shirley", "2", "--db", db, "--json"],
            &["x", "models", "rollback", "shirley", "--db", db],
            &["x", "models", "export", "shirley", "--db", db, "--out", out],
        ] {
            run(args).unwrap_or_else(|e| panic!("{args:?}: {e:#}"));
        }
        assert_eq!(std::fs::read(out).unwrap(), [1, 2, 3]);
        // Errors, not panics.
        assert!(run(&["x", "jobs", "show", "99", "--db", db]).is_err());
        assert!(run(&["x", "jobs", "retry", "1", "--db", db, "--json"]).is_ok());
        assert!(run(&["x", "jobs", "retry", "1", "--db", db]).is_err());
        assert!(run(&["x", "models", "rollback", "shirley", "--db", db]).is_err());
        assert!(run(&["x", "jobs", "list", "--db", "/nonexistent/a.sqlite"]).is_err());
    }
}
