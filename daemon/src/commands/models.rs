//! `audio2rig models list|show|activate|rollback|export`.

use std::path::PathBuf;

use anyhow::Context;
use audio2rig_jobs::{GateConfig, GateOutcome, ModelInfo, ModelStore};
use clap::Subcommand;

use super::shared::{DbArgs, Table, block_on, clip, print_json, when, when_opt};

#[derive(Debug, clap::Args)]
pub struct ModelsArgs {
    #[command(flatten)]
    db: DbArgs,
    #[command(subcommand)]
    command: ModelsCommand,
}

#[derive(Debug, Subcommand)]
enum ModelsCommand {
    /// Every model version, by character.
    List {
        /// Only this character's.
        #[arg(long)]
        character: Option<String>,
    },
    /// One version: metrics, the gate's reason, the shots it learned from.
    Show { character: String, version: u32 },
    /// Make a version active, through the gate (its skill may be worse than the active model's
    /// by at most the tolerance).
    Activate {
        character: String,
        version: u32,
        #[arg(long, default_value_t = GateConfig::default().skill_tolerance)]
        tolerance: f64,
    },
    /// Make an earlier version active again (no gate: you decided).
    Rollback {
        character: String,
        /// The version [default: the newest retired one before the active one].
        #[arg(long)]
        to: Option<u32>,
    },
    /// Write a version's bundle (checked against its sha256) to a file.
    Export {
        character: String,
        /// [default: the active version]
        version: Option<u32>,
        #[arg(long, short)]
        out: PathBuf,
    },
}

pub fn run(args: ModelsArgs) -> anyhow::Result<()> {
    block_on(run_async(args))?
}

async fn run_async(args: ModelsArgs) -> anyhow::Result<()> {
    let db = args.db.open().await?;
    let json = args.db.json;
    let store = |tolerance| {
        ModelStore::new(
            db.clone(),
            GateConfig {
                skill_tolerance: tolerance,
            },
        )
    };
    let default_store = store(GateConfig::default().skill_tolerance);
    match args.command {
        ModelsCommand::List { character } => {
            let models = default_store.list(character.as_deref()).await?;
            if json {
                return print_json(&models);
            }
            print!("{}", list_table(&models));
        }
        ModelsCommand::Show { character, version } => {
            let info = default_store.info(&character, version).await?;
            if json {
                return print_json(&info);
            }
            print!("{}", details(&info));
        }
        ModelsCommand::Activate {
            character,
            version,
            tolerance,
        } => {
            if !tolerance.is_finite() || tolerance < 0.0 {
                anyhow::bail!("--tolerance must be a number >= 0, not {tolerance}");
            }
            let outcome = store(tolerance).promote(&character, version).await?;
            match outcome {
                GateOutcome::Promoted {
                    version,
                    replaced,
                    reason,
                } => {
                    if json {
                        return print_json(&serde_json::json!({
                            "promoted": true, "version": version, "replaced": replaced, "reason": reason,
                        }));
                    }
                    let replaced = replaced
                        .map(|v| format!(", v{v} retired"))
                        .unwrap_or_default();
                    println!("{character} v{version} is active{replaced}: {reason}");
                }
                GateOutcome::Rejected { version, reason } => {
                    if json {
                        print_json(&serde_json::json!({
                            "promoted": false, "version": version, "reason": reason,
                        }))?;
                    }
                    anyhow::bail!("the gate rejected {character} v{version}: {reason}");
                }
            }
        }
        ModelsCommand::Rollback { character, to } => {
            let info = default_store.rollback(&character, to).await?;
            if json {
                return print_json(&info);
            }
            println!(
                "{character} v{} is active ({})",
                info.version,
                info.gate_reason.as_deref().unwrap_or("rolled back")
            );
        }
        ModelsCommand::Export {
            character,
            version,
            out,
        } => {
            let bundle = match version {
                Some(v) => default_store.load(&character, v).await?,
                None => default_store.load_active(&character).await?,
            };
            write_atomically(&out, &bundle.bytes)?;
            if json {
                return print_json(&serde_json::json!({ "path": out, "model": bundle.info }));
            }
            println!(
                "wrote {character} v{} to {} ({} bytes, sha256 {})",
                bundle.info.version,
                out.display(),
                bundle.bytes.len(),
                bundle.info.sha256
            );
        }
    }
    Ok(())
}

/// Never leaves a half-written bundle under the final name.
fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

fn list_table(models: &[ModelInfo]) -> String {
    let mut t = Table::new(&[
        "CHARACTER",
        "VERSION",
        "STATE",
        "SKILL",
        "PARENT",
        "SIZE",
        "SHA256",
        "CREATED",
        "GATE",
    ])
    .right(&[1, 3, 4, 5]);
    for m in models {
        let state = if m.pruned_at.is_some() {
            format!("{} (pruned)", m.state)
        } else {
            m.state.to_string()
        };
        t.row(vec![
            m.character.clone(),
            m.version.to_string(),
            state,
            format!("{:.4}", m.metrics.skill),
            m.parent_version
                .map_or_else(|| "-".into(), |v| v.to_string()),
            human_size(m.size_bytes),
            m.sha256.chars().take(12).collect(),
            when(m.created_at),
            clip(m.gate_reason.as_deref().unwrap_or(""), 70),
        ]);
    }
    t.render()
}

fn details(m: &ModelInfo) -> String {
    let mut out = String::new();
    let mut field = |name: &str, value: String| {
        // Continuation lines under the value, not under the names.
        let value = value.replace('\n', &format!("\n{:13}", ""));
        out.push_str(&format!("{name:<13}{value}\n"));
    };
    field("model", format!("{} v{}", m.character, m.version));
    field("state", m.state.to_string());
    field(
        "parent",
        m.parent_version
            .map_or_else(|| "-".into(), |v| format!("v{v}")),
    );
    field("skill", format!("{:.4}", m.metrics.skill));
    for (name, value) in &m.metrics.other {
        field(&format!("  {name}"), value.to_string());
    }
    field("gate", m.gate_reason.clone().unwrap_or_else(|| "-".into()));
    field(
        "size",
        format!("{} ({} bytes)", human_size(m.size_bytes), m.size_bytes),
    );
    field("sha256", m.sha256.clone());
    field("created", when(m.created_at));
    field("activated", when_opt(m.activated_at));
    if let Some(p) = m.pruned_at {
        field("pruned", format!("{} (bundle deleted)", when(p)));
    }
    field(
        "trained on",
        format!("{} shot version(s)", m.manifest.shots.len()),
    );
    for shot in &m.manifest.shots {
        out.push_str(&format!(
            "  {}  {}\n",
            shot.path,
            shot.content_sha256.chars().take(12).collect::<String>()
        ));
    }
    out
}

fn human_size(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["B", "KiB", "MiB", "GiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}

#[cfg(test)]
mod tests {
    use super::human_size;

    #[test]
    fn sizes_read_like_sizes() {
        assert_eq!(human_size(512), "512 B");
        assert_eq!(human_size(3 * 1024 * 1024 + 1024 * 512), "3.5 MiB");
    }
}
