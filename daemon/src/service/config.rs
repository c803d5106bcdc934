//! The daemon's config: one TOML file (`audio2rig daemon --config FILE`); `daemon/config.example.toml`
//! documents every key. Relative paths are relative to the config file's folder. A bad config is
//! an error that names the file and the key.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use audio2rig_core::character::Character;
use audio2rig_jobs::{JobKind, Location};
use serde::Deserialize;

use crate::show::layout::{Layout, Patterns};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    #[error("cannot read the config {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, or a value of the wrong type (toml's message names the key
    /// and shows the line).
    #[error("bad config {}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("bad config {}: `{key}`: {message}", path.display())]
    Invalid {
        path: PathBuf,
        key: String,
        message: String,
    },
}

/// How the folders are watched (watchexec's `Watcher`): native events (inotify, FSEvents,
/// ReadDirectoryChanges), or polling every interval for network shares (NFS, SMB) that deliver no
/// events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watcher {
    Native,
    Poll(Duration),
}

/// The whole config, resolved: paths absolute, durations parsed, characters loaded.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file it came from.
    pub path: PathBuf,
    /// The show roots watched (canonical).
    pub roots: Vec<PathBuf>,
    pub patterns: Patterns,
    /// The database: a SQLite file (the path, made absolute) or a PostgreSQL server
    /// (`postgres://...`, shared by several hosts).
    pub database: Location,
    /// What this daemon does (`role`, or `--role`): watch, work, or both.
    pub role: Role,
    /// The job kinds this daemon claims (`kinds`; by default, those of its role).
    pub kinds: Vec<JobKind>,
    /// `kinds` as written, if it was: a change of role keeps it.
    kinds_set: bool,
    /// How often this daemon says it is alive and looks for models other hosts activated.
    pub heartbeat: Duration,
    /// Other hosts' paths as this host sees them (`[paths]`).
    pub paths: crate::show::paths::PathMap,
    /// Where new model bundles go: the database (default) or a folder on shared storage.
    pub bundles: audio2rig_jobs::BundleStore,
    pub watcher: Watcher,
    /// How long a dropped WAV's size and mtime must hold still before it counts.
    pub settle: Duration,
    /// Full scans that catch whatever events were missed.
    pub reconcile_interval: Duration,
    pub characters: BTreeMap<String, Character>,
    /// Used for a drop whose shot has no published character and whose sidecar names none.
    pub default_character: Option<String>,
    pub training: TrainingConfig,
    pub workers: WorkersConfig,
    pub queue: QueueSettings,
    pub api: ApiConfig,
    pub results: ResultsConfig,
    pub limits: LimitsConfig,
    /// How long shutdown waits for running jobs before exiting anyway.
    pub shutdown_timeout: Duration,
}

/// What a daemon does (docs/scale.md): a watcher scans the roots and enqueues (and ingests
/// publishes), never training or inferring; a worker claims its kinds; `all` is both (one host).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    Watch,
    Work,
    All,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Watch => "watch",
            Role::Work => "work",
            Role::All => "all",
        }
    }

    pub fn watches(self) -> bool {
        matches!(self, Role::Watch | Role::All)
    }

    /// The kinds it claims unless `kinds` says otherwise.
    fn default_kinds(self) -> Vec<JobKind> {
        match self {
            Role::Watch => vec![JobKind::INGEST],
            Role::Work => vec![JobKind::INFER, JobKind::TRAIN],
            Role::All => vec![JobKind::INFER, JobKind::INGEST, JobKind::TRAIN],
        }
    }

    fn parse(text: &str) -> Result<Role, String> {
        match text {
            "watch" => Ok(Role::Watch),
            "work" => Ok(Role::Work),
            "all" => Ok(Role::All),
            other => Err(format!(
                "{other:?}: expected \"watch\", \"work\" or \"all\""
            )),
        }
    }
}

/// The bounds on what the daemon reads (docs/daemon.md, "Limits").
#[derive(Debug, Clone)]
pub struct LimitsConfig {
    /// A dropped or previewed WAV larger than this is refused without being read.
    pub wav_max_bytes: u64,
    /// A WAV longer than this is refused from its header, before it is decoded.
    pub wav_max_seconds: f64,
}

#[derive(Debug, Clone)]
pub struct TrainingConfig {
    /// A retrain starts this long after the last new publish of the character.
    pub quiet_period: Duration,
    /// Local time of the nightly full retrain (`HH:MM`), or none.
    pub nightly: Option<(u8, u8)>,
    /// With `nightly` off, the local time trainings that died are retried every night.
    pub retry_dead: Option<(u8, u8)>,
    /// Fewer ingested shots than this: no training yet.
    pub min_shots: usize,
    /// How much worse (skill) a candidate may be than the active model and still pass the gate.
    pub gate_tolerance: f64,
    /// Retired and rejected bundles kept per character (older ones are pruned; metadata stays).
    pub keep_versions: usize,
    /// Passed to the learning core: a size of training effort (`quick`, `normal`, `full`).
    pub effort: String,
    /// Training steps, overriding the effort's default.
    pub steps: Option<u32>,
}

#[derive(Debug, Clone)]
pub struct WorkersConfig {
    pub infer: usize,
    pub ingest: usize,
    pub train: usize,
}

#[derive(Debug, Clone)]
pub struct QueueSettings {
    pub lease: Duration,
    pub max_attempts: u32,
}

#[derive(Clone)]
pub struct ApiConfig {
    pub enabled: bool,
    pub address: SocketAddr,
    /// Bound beyond loopback: any Host header is accepted (the token is then required).
    pub allow_remote: bool,
    /// When set, every request needs `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// Connections served at once; more wait to be accepted.
    pub max_connections: usize,
    /// Previews (inference straight from the API) at once; more get 503.
    pub max_previews: usize,
    /// A client must send its request headers within this.
    pub header_timeout: Duration,
    /// A connection with no bytes either way for this long is closed.
    pub idle_timeout: Duration,
    /// A request (body read and answer) must finish within this.
    pub request_timeout: Duration,
}

// The token stays out of logs and debug output.
impl std::fmt::Debug for ApiConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ApiConfig")
            .field("enabled", &self.enabled)
            .field("address", &self.address)
            .field("allow_remote", &self.allow_remote)
            .field("token", &self.token.as_ref().map(|_| "(set)"))
            .field("max_connections", &self.max_connections)
            .field("max_previews", &self.max_previews)
            .finish_non_exhaustive()
    }
}

#[derive(Debug, Clone)]
pub struct ResultsConfig {
    /// Also write `<name>.anim` (Maya animImportExport) beside the key file.
    pub maya_anim: bool,
    /// Key every drop again when a new model version becomes active.
    pub regenerate_on_new_model: bool,
}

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
    characters: BTreeMap<String, toml::Table>,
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

pub const DEFAULT_API_ADDRESS: &str = "127.0.0.1:7450";
const DEFAULT_WAV_MAX_BYTES: u64 = 256 << 20;
const MAX_WAV_MAX_BYTES: u64 = 4 << 30;

impl Config {
    /// Reads and checks the config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses `text` as if read from `path` (relative paths resolve against its folder).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: Raw = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let base = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let base = std::fs::canonicalize(&base).unwrap_or(base);
        let invalid = |key: &str, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            message,
        };
        let dur = |key: &str, value: &Option<String>, default: Duration| match value {
            None => Ok(default),
            Some(v) => parse_duration(v).map_err(|m| invalid(key, m)),
        };

        if raw.roots.is_empty() {
            return Err(invalid("roots", "give at least one show root".into()));
        }
        let mut roots = Vec::new();
        for (i, root) in raw.roots.iter().enumerate() {
            let abs = base.join(root);
            let canonical = std::fs::canonicalize(&abs).map_err(|e| {
                invalid(
                    &format!("roots[{i}]"),
                    format!("{}: {e} (a root must be an existing folder)", abs.display()),
                )
            })?;
            if !canonical.is_dir() {
                return Err(invalid(
                    &format!("roots[{i}]"),
                    format!("{} is not a folder", abs.display()),
                ));
            }
            if roots
                .iter()
                .any(|r: &PathBuf| canonical.starts_with(r) || r.starts_with(&canonical))
            {
                return Err(invalid(
                    &format!("roots[{i}]"),
                    format!("{} overlaps another root", canonical.display()),
                ));
            }
            roots.push(canonical);
        }
        let patterns = raw.patterns.unwrap_or_default();
        Layout::with_patterns(&roots[0], patterns.clone())
            .map_err(|e| invalid("patterns", e.to_string()))?;
        let database = match Location::parse(raw.database.as_deref().unwrap_or("audio2rig.db")) {
            Location::Sqlite(file) => Location::Sqlite(base.join(file)),
            server => server,
        };
        let role = match raw.role.as_deref() {
            None => Role::All,
            Some(r) => Role::parse(r).map_err(|m| invalid("role", m))?,
        };
        let kinds_set = raw.kinds.is_some();
        let kinds = match &raw.kinds {
            None => role.default_kinds(),
            Some(list) => {
                let mut kinds = Vec::new();
                for k in list {
                    let kind = match k.as_str() {
                        "infer" => JobKind::INFER,
                        "ingest" => JobKind::INGEST,
                        "train" => JobKind::TRAIN,
                        other => {
                            return Err(invalid(
                                "kinds",
                                format!("{other:?}: expected \"infer\", \"ingest\" or \"train\""),
                            ));
                        }
                    };
                    if !kinds.contains(&kind) {
                        kinds.push(kind);
                    }
                }
                kinds
            }
        };
        let heartbeat = dur("heartbeat", &raw.heartbeat, Duration::from_secs(2))?;
        if heartbeat < Duration::from_millis(100) {
            return Err(invalid("heartbeat", "must be at least 100ms".into()));
        }
        let paths =
            crate::show::paths::PathMap::new(&raw.paths).map_err(|m| invalid("paths", m))?;
        let bundles = match &raw.models.bundles {
            None => audio2rig_jobs::BundleStore::Database,
            Some(dir) => audio2rig_jobs::BundleStore::Folder(base.join(dir)),
        };

        let w = &raw.watcher;
        let poll_interval = dur(
            "watcher.poll_interval",
            &w.poll_interval,
            Duration::from_secs(2),
        )?;
        let watcher = match w.backend.as_deref().unwrap_or("native") {
            "native" => Watcher::Native,
            "poll" => Watcher::Poll(poll_interval),
            other => {
                return Err(invalid(
                    "watcher.backend",
                    format!("{other:?}: expected \"native\" or \"poll\""),
                ));
            }
        };
        if poll_interval.is_zero() {
            return Err(invalid("watcher.poll_interval", "must be above 0".into()));
        }
        let settle = dur("watcher.settle", &w.settle, Duration::from_secs(2))?;
        let reconcile_interval = dur(
            "watcher.reconcile_interval",
            &w.reconcile_interval,
            Duration::from_secs(300),
        )?;
        if reconcile_interval < Duration::from_millis(100) {
            return Err(invalid(
                "watcher.reconcile_interval",
                "must be at least 100ms".into(),
            ));
        }

        let mut characters = BTreeMap::new();
        for (name, table) in raw.characters {
            let key = format!("characters.{name}");
            let character = load_character(&name, table, &base).map_err(|m| invalid(&key, m))?;
            characters.insert(name, character);
        }
        if let Some(default) = &raw.default_character
            && !characters.contains_key(default)
        {
            return Err(invalid(
                "default_character",
                format!("{default:?} is not one of the [characters]"),
            ));
        }

        let t = &raw.training;
        let nightly = match t.nightly.as_deref() {
            None | Some("") | Some("off") => None,
            Some(v) => Some(parse_hhmm(v).map_err(|m| invalid("training.nightly", m))?),
        };
        let retry_dead = match t.retry_dead.as_deref() {
            None => Some((2, 30)),
            Some("") | Some("off") => None,
            Some(v) => Some(parse_hhmm(v).map_err(|m| invalid("training.retry_dead", m))?),
        };
        let effort = t.effort.clone().unwrap_or_else(|| "normal".into());
        if !["quick", "normal", "full"].contains(&effort.as_str()) {
            return Err(invalid(
                "training.effort",
                format!("{effort:?}: expected \"quick\", \"normal\" or \"full\""),
            ));
        }
        let gate_tolerance = t.gate_tolerance.unwrap_or(0.01);
        if !(gate_tolerance.is_finite() && gate_tolerance >= 0.0) {
            return Err(invalid("training.gate_tolerance", "must be >= 0".into()));
        }
        let training = TrainingConfig {
            quiet_period: dur(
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
        };

        let workers = WorkersConfig {
            infer: raw.workers.infer.unwrap_or(2),
            ingest: raw.workers.ingest.unwrap_or(1),
            train: raw.workers.train.unwrap_or(1),
        };
        for (key, n) in [
            ("workers.infer", workers.infer),
            ("workers.ingest", workers.ingest),
        ] {
            if n == 0 {
                return Err(invalid(key, "needs at least 1".into()));
            }
        }

        let queue = QueueSettings {
            lease: dur("queue.lease", &raw.queue.lease, Duration::from_secs(30))?,
            max_attempts: raw.queue.max_attempts.unwrap_or(3).max(1),
        };
        if queue.lease < Duration::from_millis(300) {
            return Err(invalid("queue.lease", "must be at least 300ms".into()));
        }

        let address = raw
            .api
            .address
            .clone()
            .unwrap_or_else(|| DEFAULT_API_ADDRESS.into());
        let address: SocketAddr = address.parse().map_err(|e| {
            invalid(
                "api.address",
                format!("{address:?}: {e} (expected an IP and a port, e.g. 127.0.0.1:7450)"),
            )
        })?;
        let allow_remote = raw.api.allow_remote.unwrap_or(false);
        if !address.ip().is_loopback() && !allow_remote {
            return Err(invalid(
                "api.address",
                format!(
                    "{address} is not a loopback address; set api.allow_remote = true (and an \
                     api.token) to bind it anyway"
                ),
            ));
        }
        let token = raw.api.token.clone().filter(|t| !t.is_empty());
        if let Some(t) = &token
            && (t.len() < 16 || t.chars().any(|c| c.is_whitespace() || c.is_control()))
        {
            return Err(invalid(
                "api.token",
                "give at least 16 characters, without spaces".into(),
            ));
        }
        if allow_remote && token.is_none() {
            return Err(invalid(
                "api.token",
                "api.allow_remote = true needs a token (every request must then carry \
                 `Authorization: Bearer <token>`)"
                    .into(),
            ));
        }
        let count = |key: &str, v: Option<usize>, default: usize| match v {
            None => Ok(default),
            Some(n) if (1..=10_000).contains(&n) => Ok(n),
            Some(n) => Err(invalid(key, format!("{n}: give 1 to 10000"))),
        };
        let api = ApiConfig {
            enabled: raw.api.enabled.unwrap_or(true),
            address,
            allow_remote,
            token,
            max_connections: count("api.max_connections", raw.api.max_connections, 64)?,
            max_previews: count("api.max_previews", raw.api.max_previews, 2)?,
            header_timeout: dur(
                "api.header_timeout",
                &raw.api.header_timeout,
                Duration::from_secs(10),
            )?,
            idle_timeout: dur(
                "api.idle_timeout",
                &raw.api.idle_timeout,
                Duration::from_secs(90),
            )?,
            request_timeout: dur(
                "api.request_timeout",
                &raw.api.request_timeout,
                Duration::from_secs(60),
            )?,
        };
        for (key, d) in [
            ("api.header_timeout", api.header_timeout),
            ("api.idle_timeout", api.idle_timeout),
            ("api.request_timeout", api.request_timeout),
        ] {
            if d < Duration::from_millis(100) {
                return Err(invalid(key, "must be at least 100ms".into()));
            }
        }
        let results = ResultsConfig {
            maya_anim: raw.results.maya_anim.unwrap_or(true),
            regenerate_on_new_model: raw.results.regenerate_on_new_model.unwrap_or(false),
        };
        let wav_max_bytes = match &raw.limits.wav_max_bytes {
            None => DEFAULT_WAV_MAX_BYTES,
            Some(RawSize::Bytes(n)) => *n,
            Some(RawSize::Text(t)) => {
                parse_size(t).map_err(|m| invalid("limits.wav_max_bytes", m))?
            }
        };
        if !(1024..=MAX_WAV_MAX_BYTES).contains(&wav_max_bytes) {
            return Err(invalid(
                "limits.wav_max_bytes",
                format!("{wav_max_bytes} bytes: give 1KiB to 4GiB"),
            ));
        }
        let wav_max_seconds = dur(
            "limits.wav_max_seconds",
            &raw.limits.wav_max_seconds,
            Duration::from_secs(1800),
        )?
        .as_secs_f64();
        if !(1.0..=audio2rig_core::limits::MAX_AUDIO_SECONDS).contains(&wav_max_seconds) {
            return Err(invalid(
                "limits.wav_max_seconds",
                "give 1s to 24h".to_string(),
            ));
        }
        let limits = LimitsConfig {
            wav_max_bytes,
            wav_max_seconds,
        };
        let shutdown_timeout = dur(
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

    /// One layout per root.
    pub fn layouts(&self) -> Vec<Layout> {
        self.roots
            .iter()
            .map(|root| {
                // Checked in `from_toml`.
                Layout::with_patterns(root, self.patterns.clone())
                    .unwrap_or_else(|_| Layout::new(root))
            })
            .collect()
    }

    /// Where a running daemon records the API address it bound (the config may say port 0):
    /// beside a SQLite database, else beside the config.
    pub fn api_address_file(&self) -> PathBuf {
        let mut name = match self.database.file() {
            Some(file) => file.as_os_str().to_owned(),
            None => self.path.as_os_str().to_owned(),
        };
        name.push(".api");
        PathBuf::from(name)
    }

    /// The same config with another role (`--role`): the kinds follow it unless `kinds` was
    /// written; a watcher that would claim inference or training is refused.
    pub fn with_role(mut self, role: Role) -> Result<Config, ConfigError> {
        self.role = role;
        if !self.kinds_set {
            self.kinds = role.default_kinds();
        }
        self.check_role()?;
        Ok(self)
    }

    fn check_role(&self) -> Result<(), ConfigError> {
        if self.role == Role::Watch
            && let Some(k) = self
                .kinds
                .iter()
                .find(|k| **k == JobKind::INFER || **k == JobKind::TRAIN)
        {
            return Err(ConfigError::Invalid {
                path: self.path.clone(),
                key: "kinds".into(),
                message: format!(
                    "a watcher never trains or infers, so it cannot claim {k} jobs (role = \
                     \"watch\"); give it kinds = [\"ingest\"] or none, or run it as \"work\" or \"all\""
                ),
            });
        }
        Ok(())
    }

    /// Whether this daemon claims jobs of `kind`.
    pub fn claims(&self, kind: &JobKind) -> bool {
        self.kinds.contains(kind)
    }
}

/// `config = "file.toml"` (a character config), or the character config's keys inline.
fn load_character(name: &str, mut table: toml::Table, base: &Path) -> Result<Character, String> {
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
        .or_insert_with(|| toml::Value::String(name.to_string()));
    let text = toml::to_string(&table).map_err(|e| e.to_string())?;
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

/// `250ms`, `2s`, `1.5s`, `10m`, `1h`.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let value: f64 = number.parse().map_err(|_| {
        format!("{text:?} is not a duration (write e.g. \"500ms\", \"2s\", \"10m\", \"1h\")")
    })?;
    let seconds = match unit.trim() {
        "ms" => value / 1000.0,
        "s" => value,
        "m" | "min" => value * 60.0,
        "h" => value * 3600.0,
        _ => {
            return Err(format!(
                "{text:?}: unknown unit (use ms, s, m or h, e.g. \"2s\")"
            ));
        }
    };
    if !seconds.is_finite() || seconds > 1e9 {
        return Err(format!("{text:?} is too long"));
    }
    Ok(Duration::from_secs_f64(seconds))
}

/// `1048576`, `512KiB`, `256MiB`, `1GiB` (also KB, MB, GB as powers of 1000).
pub fn parse_size(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let value: u64 = number
        .parse()
        .map_err(|_| format!("{text:?} is not a size (write e.g. \"256MiB\")"))?;
    let scale: u64 = match unit.trim() {
        "" | "B" => 1,
        "KiB" => 1 << 10,
        "MiB" => 1 << 20,
        "GiB" => 1 << 30,
        "KB" => 1_000,
        "MB" => 1_000_000,
        "GB" => 1_000_000_000,
        _ => return Err(format!("{text:?}: unknown unit (use B, KiB, MiB or GiB)")),
    };
    value
        .checked_mul(scale)
        .ok_or_else(|| format!("{text:?} is too large"))
}

fn parse_hhmm(text: &str) -> Result<(u8, u8), String> {
    let bad = || format!("{text:?}: expected a local time HH:MM like \"02:30\", or \"off\"");
    let (h, m) = text.trim().split_once(':').ok_or_else(bad)?;
    let h: u8 = h.parse().map_err(|_| bad())?;
    let m: u8 = m.parse().map_err(|_| bad())?;
    if h > 23 || m > 59 {
        return Err(bad());
    }
    Ok((h, m))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> Result<Config, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("show")).unwrap();
        let path = dir.path().join("daemon.toml");
        let result = Config::from_toml(text, &path);
        drop(dir);
        result
    }

    #[test]
    fn defaults_and_durations() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("show")).unwrap();
        let path = dir.path().join("daemon.toml");
        let c = Config::from_toml(
            "roots = [\"show\"]\n[watcher]\nbackend = \"poll\"\npoll_interval = \"500ms\"\n\
             [characters.sam]\nfps = 24.0\n",
            &path,
        )
        .unwrap();
        assert_eq!(c.watcher, Watcher::Poll(Duration::from_millis(500)));
        assert_eq!(c.settle, Duration::from_secs(2));
        assert!(c.database.file().unwrap().ends_with("audio2rig.db"));
        assert_eq!((c.role, c.kinds.len()), (Role::All, 3));
        assert_eq!(c.characters["sam"].fps, 24.0);
        assert!(c.api.address.ip().is_loopback());
        assert_eq!(parse_duration("1.5s").unwrap(), Duration::from_millis(1500));
        assert_eq!(parse_duration("10m").unwrap(), Duration::from_secs(600));
        assert!(parse_duration("10 parsecs").is_err());
        assert_eq!(c.limits.wav_max_bytes, 256 << 20);
        assert_eq!(c.limits.wav_max_seconds, 1800.0);
        assert_eq!(parse_size("256MiB").unwrap(), 256 << 20);
        assert_eq!(parse_size("1000").unwrap(), 1000);
        assert!(parse_size("99999999999999GiB").is_err());
        assert!(parse_size("lots").is_err());
    }

    /// The documented example parses (with its example root and character file swapped in).
    #[test]
    fn the_example_config_is_valid() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("show")).unwrap();
        std::fs::create_dir(dir.path().join("characters")).unwrap();
        std::fs::write(
            dir.path().join("characters/shirley.toml"),
            "name = \"shirley\"\nfps = 30.0\n",
        )
        .unwrap();
        let text =
            include_str!("../../config.example.toml").replace("/shows/arcadia/shots", "show");
        let c = Config::from_toml(&text, &dir.path().join("daemon.toml")).unwrap();
        assert_eq!(c.characters.len(), 2);
        assert_eq!(c.characters["shirley"].fps, 30.0);
        assert_eq!(c.training.nightly, Some((2, 30)));
        assert_eq!(c.watcher, Watcher::Native);
        assert_eq!(c.api.address.port(), 7450);
    }

    #[test]
    fn roles_kinds_paths_and_a_postgres_database() {
        let c = config(
            "roots = [\"show\"]\ndatabase = \"postgres://a2r:secret@db/show\"\nrole = \"work\"\n\
             [paths]\n\"/mnt/show\" = \"/Volumes/show\"\n",
        )
        .unwrap();
        assert_eq!(c.database.backend(), audio2rig_jobs::Backend::Postgres);
        assert!(!format!("{:?}", c.database).contains("secret"));
        assert_eq!(
            (c.role, c.kinds.clone()),
            (Role::Work, vec![JobKind::INFER, JobKind::TRAIN])
        );
        assert_eq!(
            c.paths.to_local(Path::new("/mnt/show/sq010")),
            Path::new("/Volumes/show/sq010")
        );
        let watch = c.clone().with_role(Role::Watch).unwrap();
        assert_eq!(
            watch.kinds,
            vec![JobKind::INGEST],
            "the kinds follow the role"
        );
        let e = config("roots = [\"show\"]\nrole = \"watch\"\nkinds = [\"train\"]\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("kinds") && e.contains("never trains or infers"),
            "{e}"
        );
        let pinned = config("roots = [\"show\"]\nkinds = [\"train\"]\n").unwrap();
        assert!(pinned.with_role(Role::Watch).is_err(), "written kinds stay");
        let e = config("roots = [\"show\"]\nkinds = [\"render\"]\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("kinds") && e.contains("render"), "{e}");
    }

    #[test]
    fn errors_name_the_key_and_the_file() {
        let e = config("roots = [\"show\"]\n[watcher]\nbackend = \"inotify\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("watcher.backend") && e.contains("daemon.toml"),
            "{e}"
        );
        let e = config("roots = [\"show\"]\n[watcher]\nsettle = \"soon\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("watcher.settle"), "{e}");
        let e = config("roots = [\"show\"]\n[api]\naddress = \"0.0.0.0:80\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("api.address") && e.contains("loopback"), "{e}");
        let e =
            config("roots = [\"show\"]\n[api]\naddress = \"0.0.0.0:80\"\nallow_remote = true\n")
                .unwrap_err()
                .to_string();
        assert!(
            e.contains("api.token") && e.contains("needs a token"),
            "{e}"
        );
        let c = config(
            "roots = [\"show\"]\n[api]\naddress = \"0.0.0.0:80\"\nallow_remote = true\n\
             token = \"0123456789abcdef-secret\"\n",
        )
        .unwrap();
        assert!(
            !format!("{:?}", c.api).contains("secret"),
            "the token stays out of logs"
        );
        let e = config("roots = [\"show\"]\n[api]\ntoken = \"short\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("api.token"), "{e}");
        let e = config("roots = [\"show\"]\n[watcher]\nsetle = \"1s\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("setle") && e.contains("daemon.toml"), "{e}");
        let e = config("roots = [\"nowhere\"]\n").unwrap_err().to_string();
        assert!(e.contains("roots[0]"), "{e}");
        let e = config("roots = [\"show\"]\ndefault_character = \"bob\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("default_character"), "{e}");
        let e = config("roots = [\"show\"]\n[limits]\nwav_max_bytes = \"1TiB\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("limits.wav_max_bytes"), "{e}");
        let e = config("roots = [\"show\"]\n[limits]\nwav_max_seconds = \"48h\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("limits.wav_max_seconds"), "{e}");
        let e = config("roots = [\"show\"]\n[characters.sam]\nfps = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("characters.sam") && e.contains("fps"), "{e}");
    }
}
