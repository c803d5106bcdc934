//! `audio2rig train`: trains every face part of a character from publish folders into one model
//! bundle, with a progress bar per network (losses in the message).

use std::path::{Path, PathBuf};
use std::time::Duration;

use audio2rig_core::character::Character;
use audio2rig_core::coverage::{Coverage, coverage};
use audio2rig_core::dataset::Take;
use audio2rig_core::formats::sha256_file;
use audio2rig_core::manner_check;
use audio2rig_core::nets::bundle::{Bundle, FitReport, KeySource};
use audio2rig_core::nets::{self, Net, Progress, TrainConfig, TrainInput};
use audio2rig_core::{Error, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::show::takes;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Publishes to learn from: version folders, or folders above them (the newest version of
    /// each shot is used).
    #[arg(long, required = true, num_args = 1..)]
    pub publishes: Vec<PathBuf>,
    /// Where the model bundle is written.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Character config (TOML) with emotions and face parts; default: the publishes' character
    /// with the default emotions and parts.
    #[arg(long)]
    pub character: Option<PathBuf>,
    /// The take the first AudioNet holds out (a substring of its name); default: the last one
    /// found.
    #[arg(long)]
    pub validation: Option<String>,
    /// Training config (JSON or TOML, any subset of the fields; docs/networks.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one config field: `--set audio.schedule.epochs=20` (value as JSON, else text).
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub overrides: Vec<String>,
    /// Incremental training: start from this bundle's weights, on all the data, with a shorter
    /// schedule; the new bundle records it as its parent.
    #[arg(long)]
    pub parent: Option<PathBuf>,
    /// A very small, fast network configuration (smoke tests).
    #[arg(long)]
    pub tiny: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// What `train` needs, without the command line.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub publishes: Vec<PathBuf>,
    pub out: PathBuf,
    pub character: Option<PathBuf>,
    pub validation: Option<String>,
    pub config: TrainConfig,
    pub parent: Option<PathBuf>,
    pub progress: bool,
    pub device: tch::Device,
}

pub fn run(args: TrainArgs, device: tch::Device) -> anyhow::Result<()> {
    let base = if args.tiny {
        TrainConfig::tiny()
    } else {
        TrainConfig::default()
    };
    let config = load_config(base, args.config.as_deref(), &args.overrides)?;
    let bundle = train(&TrainOptions {
        publishes: args.publishes,
        out: args.out.clone(),
        character: args.character,
        validation: args.validation,
        config,
        parent: args.parent,
        progress: !args.quiet,
        device,
    })?;
    println!("{}", summary(&bundle));
    println!(
        "model {} v{} written to {}",
        bundle.header.id,
        bundle.header.version,
        args.out.display()
    );
    Ok(())
}

/// A config from defaults, an optional file (JSON or TOML) and `path=value` overrides.
pub fn load_config(
    base: TrainConfig,
    file: Option<&Path>,
    overrides: &[String],
) -> Result<TrainConfig> {
    let mut value =
        serde_json::to_value(&base).map_err(|e| Error::Invalid(format!("training config: {e}")))?;
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let patch: serde_json::Value = if path.extension().is_some_and(|e| e == "toml") {
            let t: toml::Value =
                toml::from_str(&text).map_err(|e| Error::format(path, format!("bad TOML: {e}")))?;
            serde_json::to_value(t).map_err(|e| Error::format(path, e.to_string()))?
        } else {
            serde_json::from_str(&text)
                .map_err(|e| Error::format(path, format!("bad JSON: {e}")))?
        };
        merge(&mut value, patch);
    }
    for o in overrides {
        let (path, raw) = o.split_once('=').ok_or_else(|| {
            Error::Invalid(format!(
                "--set {o}: expected PATH=VALUE (audio.schedule.epochs=20)"
            ))
        })?;
        let v: serde_json::Value =
            serde_json::from_str(raw).unwrap_or_else(|_| serde_json::Value::String(raw.into()));
        let mut at = &mut value;
        for key in path.split('.') {
            at = at
                .get_mut(key)
                .ok_or_else(|| Error::Invalid(format!("--set {o}: no config field {path:?}")))?;
        }
        *at = v;
    }
    let config: TrainConfig = serde_json::from_value(value)
        .map_err(|e| Error::Invalid(format!("training config: {e}")))?;
    config
        .validate()
        .map_err(|e| Error::Invalid(format!("training config: {e}")))?;
    Ok(config)
}

fn merge(base: &mut serde_json::Value, patch: serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// A character's takes loaded from publish folders, with the sha256 of each publish.json.
pub struct Loaded {
    pub character: Character,
    pub takes: Vec<Take>,
    pub publish_sha256: Vec<String>,
}

/// Loads the publishes (one character's, or a cast's members') and the character config
/// (default: the publishes' character with the default emotions and parts), at the takes' frame
/// rate.
pub fn load_publishes(publishes: &[PathBuf], character: Option<&Path>) -> Result<Loaded> {
    let mut loaded: Vec<(Take, String, String)> = Vec::new();
    for path in publishes {
        let found = takes::find_publishes(path)?;
        if found.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no publish.json found under it",
                path.display()
            )));
        }
        for f in &found {
            let sha = sha256_file(&f.dir.join("publish.json"))?;
            loaded.push((takes::load(f)?, sha, f.publish.character.clone()));
        }
    }
    let names: std::collections::BTreeSet<&str> =
        loaded.iter().map(|(_, _, c)| c.as_str()).collect();
    let fps = loaded.first().map_or(24.0, |(t, _, _)| t.fps);
    let mut character = match character {
        Some(path) => Character::read(path)?,
        None if names.len() > 1 => {
            return Err(Error::Invalid(format!(
                "the publishes are for several characters ({}): train one character at a time, \
                 or give a cast's config (--character) that names them (docs/character.md, \
                 \"Casts\")",
                names.into_iter().collect::<Vec<_>>().join(", ")
            )));
        }
        None => Character::new(names.first().copied().unwrap_or("character"), fps),
    };
    if let Some(other) = names.iter().find(|n| !character.accepts(n)) {
        return Err(Error::Invalid(match &character.cast {
            Some(cast) => format!(
                "the publishes of character {other:?} are not of the cast {:?} ({})",
                character.name,
                cast.members.join(", ")
            ),
            None if names.len() > 1 => format!(
                "the publishes are for several characters ({}) but the config is for {:?} \
                 alone: give a cast's config to train them together",
                names.iter().copied().collect::<Vec<_>>().join(", "),
                character.name
            ),
            None => format!(
                "the publishes are for character {other:?} but the character config names {:?}",
                character.name
            ),
        }));
    }
    character.fps = fps;
    let (takes, publish_sha256) = loaded.into_iter().map(|(t, s, _)| (t, s)).unzip();
    Ok(Loaded {
        character,
        takes,
        publish_sha256,
    })
}

/// Loads the publishes (with their publish.json hashes), trains and writes the bundle.
pub fn train(opts: &TrainOptions) -> Result<Bundle> {
    let Loaded {
        character,
        takes,
        publish_sha256: shas,
    } = load_publishes(&opts.publishes, opts.character.as_deref())?;
    let validation = match &opts.validation {
        Some(v) => Some(
            takes
                .iter()
                .position(|t| t.name.contains(v.as_str()))
                .ok_or_else(|| Error::Invalid(format!("--validation {v}: no publish matches")))?,
        ),
        None => None,
    };
    let parent = match &opts.parent {
        Some(p) => Some(Bundle::load(p)?),
        None => None,
    };
    if let Some(p) = &parent
        && p.header.character.name != character.name
    {
        return Err(Error::Invalid(format!(
            "the parent model is for character {:?}, the publishes for {:?}",
            p.header.character.name, character.name
        )));
    }
    let mut progress = Bars::new(opts.progress);
    // Too little data trains anyway (a first model beats none), but says so, with its figures.
    for warning in coverage(&character, &takes)
        .iter()
        .flat_map(Coverage::warnings)
    {
        tracing::warn!("{warning}");
    }
    // A publish whose curves say another manner than its label trains anyway (the label may be
    // right), but says which channels disagree.
    for doubt in manner_check::doubts_of_takes(&character, &takes) {
        tracing::warn!("manner: {doubt}");
    }
    let bundle = nets::train(
        &TrainInput {
            character: &character,
            takes: &takes,
            publish_sha256: shas,
            validation,
            config: opts.config.clone(),
            parent: parent.as_ref(),
            device: opts.device,
        },
        &mut progress,
    )?;
    bundle.save(&opts.out)?;
    Ok(bundle)
}

/// One line per part: timings and the validation metrics.
pub fn summary(bundle: &Bundle) -> String {
    let h = &bundle.header;
    let mut out = format!(
        "trained {} part(s) of {} on {} take(s) in {:.1} s{}\n",
        h.parts.len(),
        h.character.name,
        h.manifest.len(),
        h.training.seconds,
        h.parent
            .as_ref()
            .map(|p| format!(" (incremental, from {} v{})", p.id, p.version))
            .unwrap_or_default()
    );
    for (p, t) in h.parts.iter().zip(&h.training.parts) {
        let m = &p.metrics;
        out.push_str(&format!(
            "  {}: {} channels, {} AudioNet(s), {:.1} s; C-VAE rebuild skill {:.3}",
            p.name,
            p.channels.len(),
            t.members.len().max(usize::from(t.audio.is_some())),
            t.seconds,
            m.cvae_recon_skill
        ));
        if let (Some(d), Some(k)) = (&m.dense, &m.keys) {
            let keyed = match (p.has_key_net, p.keys_from) {
                (true, KeySource::Keynet) => "KeyNet's keys",
                _ => "the reduction rule on the decoded curve",
            };
            out.push_str(&format!(
                "; held out ({}): key file ({keyed}) skill {:.3} corr {:.3} jitter {:.2} key_f1 \
                 {:.3} key_ratio {:.2}",
                m.validation_take, k.skill, k.corr, k.jitter_ratio, k.key_f1, k.key_count_ratio,
            ));
            if p.has_key_net {
                out.push_str(&format!(
                    "; the rule on the decoded curve: skill {:.3} key_f1 {:.3}",
                    d.skill, d.key_f1
                ));
            }
        }
        if !p.fallback.is_empty() {
            out.push_str(&format!(
                "; {} of {} channels do not follow the audio (held-out correlation <= {}) and \
                 hold the emotion pose: {}",
                p.fallback.len(),
                p.channels.len(),
                h.config.audio.fallback_corr,
                p.fallback.join(", ")
            ));
        }
        if let Some(e) = &m.emotion {
            out.push_str(&format!(
                "; emotion classifier: real {:.1} %, decoded {:.1} %, swapped {:.1} %",
                100.0 * e.real_accuracy,
                100.0 * e.prior_accuracy,
                100.0 * e.swapped_accuracy
            ));
        }
        out.push('\n');
    }
    for s in &h.skipped_parts {
        out.push_str(&format!("  {}: skipped ({})\n", s.name, s.reason));
    }
    out
}

/// Progress bars (indicatif) on stderr: one per network, the losses in the message.
pub struct Bars {
    enabled: bool,
    bar: Option<ProgressBar>,
}

impl Bars {
    pub fn new(enabled: bool) -> Self {
        Bars { enabled, bar: None }
    }
}

impl Progress for Bars {
    fn start(&mut self, part: &str, net: Net, epochs: usize) {
        if !self.enabled {
            return;
        }
        let bar = ProgressBar::with_draw_target(Some(epochs as u64), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>18} [{bar:30}] {pos}/{len} epochs {elapsed} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_prefix(format!("{part} {net}"));
        bar.enable_steady_tick(Duration::from_millis(500));
        self.bar = Some(bar);
    }

    fn epoch(&mut self, _part: &str, _net: Net, epoch: usize, train_loss: f64) {
        if let Some(bar) = &self.bar {
            bar.set_position(epoch as u64);
            bar.set_message(format!("train loss {train_loss:.4}"));
        }
    }

    fn finish(&mut self, part: &str, net: Net, r: &FitReport) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        if self.enabled {
            let val = match (r.initial_val_loss, r.best_val_loss) {
                (Some(a), Some(b)) => {
                    format!(", val {a:.4} -> {b:.4} (best epoch {})", r.best_epoch)
                }
                _ => String::new(),
            };
            eprintln!(
                "{part} {net}: {} epochs in {:.1} s, train loss {:.4} -> {:.4}{val}",
                r.epochs, r.seconds, r.first_train_loss, r.last_train_loss,
            );
        }
    }

    fn message(&mut self, text: &str) {
        if self.enabled {
            eprintln!("{text}");
        }
    }
}
