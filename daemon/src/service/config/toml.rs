//! Reading the config file: the TOML as written ([`Raw`]: every key optional but the roots), then
//! one step per section, each resolving its values and checking them, in the file's order.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use audio2rig_core::character::Character;
use audio2rig_jobs::{JobKind, Location};
use serde::Deserialize;

use super::values::{parse_duration, parse_hhmm, parse_size};
use super::{
    ApiConfig, Config, ConfigError, DEFAULT_API_ADDRESS, DEFAULT_WAV_MAX_BYTES, LimitsConfig,
    MAX_WAV_MAX_BYTES, QueueSettings, ResultsConfig, Role, TrainingConfig, Watcher, WorkersConfig,
};
use crate::service::engine::Effort;
use crate::show::layout::{Layout, Patterns};

// The file as written: everything optional but the roots.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    roots: Vec<PathBuf>,
    #[serde(default)]
    patterns: Option<Patterns>,
    #[serde(default)]
    database: Option<String>,
    #[serde(default)]
    role: Option<String>,
    #[serde(default)]
    kinds: Option<Vec<String>>,
    #[serde(default)]
    heartbeat: Option<String>,
    #[serde(default)]
    paths: BTreeMap<PathBuf, PathBuf>,
    #[serde(default)]
    models: RawModels,
    #[serde(default)]
    watcher: RawWatcher,
    #[serde(default)]
    characters: BTreeMap<String, ::toml::Table>,
    #[serde(default)]
    default_character: Option<String>,
    #[serde(default)]
    training: RawTraining,
    #[serde(default)]
    workers: RawWorkers,
    #[serde(default)]
    queue: RawQueue,
    #[serde(default)]
    api: RawApi,
    #[serde(default)]
    results: RawResults,
    #[serde(default)]
    limits: RawLimits,
    #[serde(default)]
    shutdown_timeout: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModels {
    bundles: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimits {
    wav_max_bytes: Option<RawSize>,
    wav_max_seconds: Option<String>,
}

/// A size: bytes, or text with a unit (`"256MiB"`).
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RawSize {
    Bytes(u64),
    Text(String),
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWatcher {
    backend: Option<String>,
    poll_interval: Option<String>,
    settle: Option<String>,
    reconcile_interval: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTraining {
    quiet_period: Option<String>,
    nightly: Option<String>,
    retry_dead: Option<String>,
    min_shots: Option<usize>,
    gate_tolerance: Option<f64>,
    keep_versions: Option<usize>,
    effort: Option<String>,
    steps: Option<u32>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorkers {
    infer: Option<usize>,
    ingest: Option<usize>,
    train: Option<usize>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawQueue {
    lease: Option<String>,
    max_attempts: Option<u32>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawApi {
    enabled: Option<bool>,
    address: Option<String>,
    /// Binding anything but loopback must be asked for explicitly.
    allow_remote: Option<bool>,
    token: Option<String>,
    max_connections: Option<usize>,
    max_previews: Option<usize>,
    header_timeout: Option<String>,
    idle_timeout: Option<String>,
    request_timeout: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawResults {
    maya_anim: Option<bool>,
    regenerate_on_new_model: Option<bool>,
}

impl Config {
    /// Parses `text` as if read from `path` (relative paths resolve against its folder).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: Raw = ::toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let base = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let base = std::fs::canonicalize(&base).unwrap_or(base);
        let r = Reader { path, base };

        let roots = r.roots(&raw.roots)?;
        let patterns = raw.patterns.unwrap_or_default();
        Layout::with_patterns(&roots[0], patterns.clone())
            .map_err(|e| r.invalid("patterns", e.to_string()))?;
        let database = match Location::parse(raw.database.as_deref().unwrap_or("audio2rig.db")) {
            Location::Sqlite(file) => Location::Sqlite(r.base.join(file)),
            server => server,
        };
        let role = match raw.role.as_deref() {
            None => Role::All,
            Some(v) => Role::parse(v).map_err(|m| r.invalid("role", m))?,
        };
        let kinds_set = raw.kinds.is_some();
        let kinds = match &raw.kinds {
            None => role.default_kinds(),
            Some(list) => r.kinds(list)?,
        };
        let heartbeat = r.dur("heartbeat", &raw.heartbeat, Duration::from_secs(2))?;
        if heartbeat < Duration::from_millis(100) {
            return Err(r.invalid("heartbeat", "must be at least 100ms".into()));
        }
        let paths =
            crate::show::paths::PathMap::new(&raw.paths).map_err(|m| r.invalid("paths", m))?;
        let bundles = match &raw.models.bundles {
            None => audio2rig_jobs::BundleStore::Database,
            Some(dir) => audio2rig_jobs::BundleStore::Folder(r.base.join(dir)),
        };
        let (watcher, settle, reconcile_interval) = r.watcher(&raw.watcher)?;
        let characters = r.characters(raw.characters, raw.default_character.as_deref())?;
        let training = r.training(&raw.training)?;
        let workers = r.workers(&raw.workers)?;
        let queue = r.queue(&raw.queue)?;
        let api = r.api(&raw.api)?;
        let results = ResultsConfig {
            maya_anim: raw.results.maya_anim.unwrap_or(true),
            regenerate_on_new_model: raw.results.regenerate_on_new_model.unwrap_or(false),
        };
        let limits = r.limits(&raw.limits)?;
        let shutdown_timeout = r.dur(
            "shutdown_timeout",
            &raw.shutdown_timeout,
            Duration::from_secs(30),
        )?;
        let config = Config {
            path: path.to_path_buf(),
            roots,
            patterns,
            database,
            role,
            kinds,
            kinds_set,
            heartbeat,
            paths,
            bundles,
            watcher,
            settle,
            reconcile_interval,
            characters,
            default_character: raw.default_character,
            training,
            workers,
            queue,
            api,
            results,
            limits,
            shutdown_timeout,
        };
        config.check_role()?;
        Ok(config)
    }
}

/// The file being read: its errors name it, and its relative paths resolve against its folder.
struct Reader<'a> {
    path: &'a Path,
    base: PathBuf,
}

impl Reader<'_> {
    fn invalid(&self, key: &str, message: String) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_path_buf(),
            key: key.to_string(),
            message,
        }
    }

    /// A duration, or `default` when the key is not written.
    fn dur(
        &self,
        key: &str,
        value: &Option<String>,
        default: Duration,
    ) -> Result<Duration, ConfigError> {
        match value {
            None => Ok(default),
            Some(v) => parse_duration(v).map_err(|m| self.invalid(key, m)),
        }
    }

    /// `roots`: existing folders, canonical, none inside another.
    fn roots(&self, written: &[PathBuf]) -> Result<Vec<PathBuf>, ConfigError> {
        if written.is_empty() {
            return Err(self.invalid("roots", "give at least one show root".into()));
        }
        let mut roots = Vec::new();
        for (i, root) in written.iter().enumerate() {
            let abs = self.base.join(root);
            let canonical = std::fs::canonicalize(&abs).map_err(|e| {
                self.invalid(
                    &format!("roots[{i}]"),
                    format!("{}: {e} (a root must be an existing folder)", abs.display()),
                )
            })?;
            if !canonical.is_dir() {
                return Err(self.invalid(
                    &format!("roots[{i}]"),
                    format!("{} is not a folder", abs.display()),
                ));
            }
            if roots
                .iter()
                .any(|r: &PathBuf| canonical.starts_with(r) || r.starts_with(&canonical))
            {
                return Err(self.invalid(
                    &format!("roots[{i}]"),
                    format!("{} overlaps another root", canonical.display()),
                ));
            }
            roots.push(canonical);
        }
        Ok(roots)
    }

    /// `kinds` as written: each once, in the written order.
    fn kinds(&self, list: &[String]) -> Result<Vec<JobKind>, ConfigError> {
        let mut kinds = Vec::new();
        for k in list {
            let kind = match k.as_str() {
                "infer" => JobKind::INFER,
                "ingest" => JobKind::INGEST,
                "train" => JobKind::TRAIN,
                other => {
                    return Err(self.invalid(
                        "kinds",
                        format!("{other:?}: expected \"infer\", \"ingest\" or \"train\""),
                    ));
                }
            };
            if !kinds.contains(&kind) {
                kinds.push(kind);
            }
        }
        Ok(kinds)
    }

    /// `[watcher]`: the backend, the settle time and the reconcile interval.
    fn watcher(&self, w: &RawWatcher) -> Result<(Watcher, Duration, Duration), ConfigError> {
        let poll_interval = self.dur(
            "watcher.poll_interval",
            &w.poll_interval,
            Duration::from_secs(2),
        )?;
        let watcher = match w.backend.as_deref().unwrap_or("native") {
            "native" => Watcher::Native,
            "poll" => Watcher::Poll(poll_interval),
            other => {
                return Err(self.invalid(
                    "watcher.backend",
                    format!("{other:?}: expected \"native\" or \"poll\""),
                ));
            }
        };
        if poll_interval.is_zero() {
            return Err(self.invalid("watcher.poll_interval", "must be above 0".into()));
        }
        let settle = self.dur("watcher.settle", &w.settle, Duration::from_secs(2))?;
        let reconcile_interval = self.dur(
            "watcher.reconcile_interval",
            &w.reconcile_interval,
            Duration::from_secs(300),
        )?;
        if reconcile_interval < Duration::from_millis(100) {
            return Err(self.invalid(
                "watcher.reconcile_interval",
                "must be at least 100ms".into(),
            ));
        }
        Ok((watcher, settle, reconcile_interval))
    }

    /// `[characters.*]`, and `default_character`, which must be one of them.
    fn characters(
        &self,
        tables: BTreeMap<String, ::toml::Table>,
        default: Option<&str>,
    ) -> Result<BTreeMap<String, Character>, ConfigError> {
        let mut characters = BTreeMap::new();
        for (name, table) in tables {
            let key = format!("characters.{name}");
            let character =
                load_character(&name, table, &self.base).map_err(|m| self.invalid(&key, m))?;
            characters.insert(name, character);
        }
        self.check_casts(&characters)?;
        if let Some(default) = default
            && crate::show::character::serving(&characters, default).is_none()
        {
            return Err(self.invalid(
                "default_character",
                format!(
                    "{default:?} is not one of the [characters] (nor a member of a cast): give \
                     one of {}",
                    crate::show::character::speakers(&characters).join(", ")
                ),
            ));
        }
        Ok(characters)
    }

    /// Every speaker has one model: a cast's member is no configured character and no member
    /// of another cast (its publishes and drops would belong to two models).
    fn check_casts(&self, characters: &BTreeMap<String, Character>) -> Result<(), ConfigError> {
        let mut member_of: BTreeMap<&str, &str> = BTreeMap::new();
        for (cast_name, c) in characters {
            // A cast by manner's members are manners of its own character, not speakers.
            let Some(cast) = c.cast.as_ref().filter(|_| c.manners().is_none()) else {
                continue;
            };
            let key = format!("characters.{cast_name}.cast.members");
            for member in &cast.members {
                if characters.contains_key(member) {
                    return Err(self.invalid(
                        &key,
                        format!(
                            "{member:?} is also configured as [characters.{member}]: a member's \
                             publishes and drops are the cast's; remove one of the two"
                        ),
                    ));
                }
                if let Some(other) = member_of.insert(member, cast_name) {
                    return Err(self.invalid(
                        &key,
                        format!(
                            "{member:?} is also a member of the cast {other:?}: a character \
                             belongs to one cast at most"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `[training]`.
    fn training(&self, t: &RawTraining) -> Result<TrainingConfig, ConfigError> {
        // On by default: the product retrains nightly as well as after publishes.
        let nightly = match t.nightly.as_deref() {
            None => Some((2, 30)),
            Some("") | Some("off") => None,
            Some(v) => Some(parse_hhmm(v).map_err(|m| self.invalid("training.nightly", m))?),
        };
        let retry_dead = match t.retry_dead.as_deref() {
            None => Some((2, 30)),
            Some("") | Some("off") => None,
            Some(v) => Some(parse_hhmm(v).map_err(|m| self.invalid("training.retry_dead", m))?),
        };
        let effort = match t.effort.as_deref() {
            None => Effort::default(),
            Some(v) => v.parse().map_err(|m| self.invalid("training.effort", m))?,
        };
        let gate_tolerance = t.gate_tolerance.unwrap_or(0.01);
        if !(gate_tolerance.is_finite() && gate_tolerance >= 0.0) {
            return Err(self.invalid("training.gate_tolerance", "must be >= 0".into()));
        }
        Ok(TrainingConfig {
            quiet_period: self.dur(
                "training.quiet_period",
                &t.quiet_period,
                Duration::from_secs(600),
            )?,
            nightly,
            retry_dead,
            min_shots: t.min_shots.unwrap_or(2).max(1),
            gate_tolerance,
            keep_versions: t.keep_versions.unwrap_or(5),
            effort,
            steps: t.steps,
        })
    }

    /// `[workers]`: inference and ingest need one at least (training may be off: 0).
    fn workers(&self, w: &RawWorkers) -> Result<WorkersConfig, ConfigError> {
        let workers = WorkersConfig {
            infer: w.infer.unwrap_or(2),
            ingest: w.ingest.unwrap_or(1),
            train: w.train.unwrap_or(1),
        };
        for (key, n) in [
            ("workers.infer", workers.infer),
            ("workers.ingest", workers.ingest),
        ] {
            if n == 0 {
                return Err(self.invalid(key, "needs at least 1".into()));
            }
        }
        Ok(workers)
    }

    /// `[queue]`.
    fn queue(&self, q: &RawQueue) -> Result<QueueSettings, ConfigError> {
        let queue = QueueSettings {
            lease: self.dur("queue.lease", &q.lease, Duration::from_secs(30))?,
            max_attempts: q.max_attempts.unwrap_or(3).max(1),
        };
        if queue.lease < Duration::from_millis(300) {
            return Err(self.invalid("queue.lease", "must be at least 300ms".into()));
        }
        Ok(queue)
    }

    /// `[api]`: beyond loopback only when asked for, and then with a token.
    fn api(&self, a: &RawApi) -> Result<ApiConfig, ConfigError> {
        let address = a
            .address
            .clone()
            .unwrap_or_else(|| DEFAULT_API_ADDRESS.into());
        let address: SocketAddr = address.parse().map_err(|e| {
            self.invalid(
                "api.address",
                format!("{address:?}: {e} (expected an IP and a port, e.g. 127.0.0.1:7450)"),
            )
        })?;
        let allow_remote = a.allow_remote.unwrap_or(false);
        if !address.ip().is_loopback() && !allow_remote {
            return Err(self.invalid(
                "api.address",
                format!(
                    "{address} is not a loopback address; set api.allow_remote = true (and an \
                     api.token) to bind it anyway"
                ),
            ));
        }
        let token = self.token(a, allow_remote)?;
        let count = |key: &str, v: Option<usize>, default: usize| match v {
            None => Ok(default),
            Some(n) if (1..=10_000).contains(&n) => Ok(n),
            Some(n) => Err(self.invalid(key, format!("{n}: give 1 to 10000"))),
        };
        let api = ApiConfig {
            enabled: a.enabled.unwrap_or(true),
            address,
            allow_remote,
            token,
            max_connections: count("api.max_connections", a.max_connections, 64)?,
            max_previews: count("api.max_previews", a.max_previews, 2)?,
            header_timeout: self.dur(
                "api.header_timeout",
                &a.header_timeout,
                Duration::from_secs(10),
            )?,
            idle_timeout: self.dur("api.idle_timeout", &a.idle_timeout, Duration::from_secs(90))?,
            request_timeout: self.dur(
                "api.request_timeout",
                &a.request_timeout,
                Duration::from_secs(60),
            )?,
        };
        for (key, d) in [
            ("api.header_timeout", api.header_timeout),
            ("api.idle_timeout", api.idle_timeout),
            ("api.request_timeout", api.request_timeout),
        ] {
            if d < Duration::from_millis(100) {
                return Err(self.invalid(key, "must be at least 100ms".into()));
            }
        }
        Ok(api)
    }

    /// `api.token`: none (empty is none), or 16 characters at least; required beyond loopback.
    fn token(&self, a: &RawApi, allow_remote: bool) -> Result<Option<String>, ConfigError> {
        let token = a.token.clone().filter(|t| !t.is_empty());
        if let Some(t) = &token
            && (t.len() < 16 || t.chars().any(|c| c.is_whitespace() || c.is_control()))
        {
            return Err(self.invalid(
                "api.token",
                "give at least 16 characters, without spaces".into(),
            ));
        }
        if allow_remote && token.is_none() {
            return Err(self.invalid(
                "api.token",
                "api.allow_remote = true needs a token (every request must then carry \
                 `Authorization: Bearer <token>`)"
                    .into(),
            ));
        }
        Ok(token)
    }

    /// `[limits]`.
    fn limits(&self, l: &RawLimits) -> Result<LimitsConfig, ConfigError> {
        let wav_max_bytes = match &l.wav_max_bytes {
            None => DEFAULT_WAV_MAX_BYTES,
            Some(RawSize::Bytes(n)) => *n,
            Some(RawSize::Text(t)) => {
                parse_size(t).map_err(|m| self.invalid("limits.wav_max_bytes", m))?
            }
        };
        if !(1024..=MAX_WAV_MAX_BYTES).contains(&wav_max_bytes) {
            return Err(self.invalid(
                "limits.wav_max_bytes",
                format!("{wav_max_bytes} bytes: give 1KiB to 4GiB"),
            ));
        }
        let wav_max_seconds = self
            .dur(
                "limits.wav_max_seconds",
                &l.wav_max_seconds,
                Duration::from_secs(1800),
            )?
            .as_secs_f64();
        if !(1.0..=audio2rig_core::limits::MAX_AUDIO_SECONDS).contains(&wav_max_seconds) {
            return Err(self.invalid("limits.wav_max_seconds", "give 1s to 24h".to_string()));
        }
        Ok(LimitsConfig {
            wav_max_bytes,
            wav_max_seconds,
        })
    }
}

/// `config = "file.toml"` (a character config), or the character config's keys inline (a cast:
/// its `[cast]` table, in the file or as `[characters.<name>.cast]`).
fn load_character(name: &str, mut table: ::toml::Table, base: &Path) -> Result<Character, String> {
    if let Some(file) = table.remove("config") {
        let file = file
            .as_str()
            .ok_or("`config` must be a path to a character config (TOML)")?;
        if !table.is_empty() {
            return Err(
                "give either `config = \"file.toml\"` or the character's keys inline, not both"
                    .into(),
            );
        }
        let path = base.join(file);
        let character = Character::read(&path).map_err(|e| e.to_string())?;
        if character.name != name {
            return Err(format!(
                "{} names the character {:?}, not {name:?}",
                path.display(),
                character.name
            ));
        }
        return Ok(character);
    }
    table
        .entry("name")
        .or_insert_with(|| ::toml::Value::String(name.to_string()));
    let text = ::toml::to_string(&table).map_err(|e| e.to_string())?;
    let character = Character::from_toml(&text, Path::new(&format!("[characters.{name}]")))
        .map_err(|e| e.to_string())?;
    if character.name != name {
        return Err(format!(
            "`name` is {:?}; it must be {name:?}",
            character.name
        ));
    }
    Ok(character)
}
