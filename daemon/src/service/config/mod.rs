//! The daemon's config: one TOML file (`audio2rig daemon --config FILE`); `daemon/config.example.toml`
//! documents every key. Relative paths are relative to the config file's folder. A bad config is
//! an error that names the file and the key.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use audio2rig_core::character::Character;
use audio2rig_jobs::{JobKind, Location};

use crate::show::layout::{Layout, Patterns};

mod toml;
mod values;

pub use values::{parse_duration, parse_size};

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
    /// Local time of the nightly full retrain (`HH:MM`; 02:30 unless the config says), or none
    /// (`"off"`).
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
    pub effort: crate::service::engine::Effort,
    /// Caps every network's epochs (the effort's schedules, at most this many).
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
        assert_eq!(c.training.nightly, Some((2, 30)));
        assert_eq!(c.training.retry_dead, Some((2, 30)));
        // The tools' database default is the daemon's, in the current folder.
        assert_eq!(
            crate::commands::shared::DEFAULT_DB,
            c.database.file().unwrap().file_name().unwrap()
        );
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
            include_str!("../../../config.example.toml").replace("/shows/arcadia/shots", "show");
        let c = Config::from_toml(&text, &dir.path().join("daemon.toml")).unwrap();
        assert_eq!(c.characters.len(), 2);
        assert_eq!(c.characters["shirley"].fps, 30.0);
        assert_eq!(c.training.nightly, Some((2, 30)));
        assert_eq!(c.watcher, Watcher::Native);
        assert_eq!(c.api.address.port(), 7450);
    }

    #[test]
    fn the_nightly_retrain_can_be_turned_off() {
        let c = config("roots = [\"show\"]\n[training]\nnightly = \"off\"\n").unwrap();
        assert_eq!(c.training.nightly, None);
        assert_eq!(c.training.retry_dead, Some((2, 30)));
        let c = config("roots = [\"show\"]\n[training]\nnightly = \"23:05\"\n").unwrap();
        assert_eq!(c.training.nightly, Some((23, 5)));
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

    /// A cast is configured like a character, from its file or inline; a member belongs to one
    /// model only.
    #[test]
    fn casts_from_a_file_or_inline_and_members_in_one_place() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("show")).unwrap();
        std::fs::create_dir(dir.path().join("casts")).unwrap();
        std::fs::write(
            dir.path().join("casts/duo.toml"),
            "name = \"duo\"\n[cast]\nmembers = [\"ann\", \"bob\"]\n",
        )
        .unwrap();
        let path = dir.path().join("daemon.toml");
        let load =
            |tables: &str| Config::from_toml(&format!("roots = [\"show\"]\n{tables}"), &path);
        let c = load(
            "default_character = \"bob\"\n[characters.duo]\nconfig = \"casts/duo.toml\"\n\
             [characters.trio]\nfps = 30.0\n[characters.trio.cast]\nmembers = [\"cy\", \"di\"]\n",
        )
        .unwrap();
        assert_eq!(
            c.characters["duo"].cast.as_ref().unwrap().members,
            ["ann", "bob"]
        );
        assert_eq!(c.characters["trio"].fps, 30.0);
        assert!(c.characters["trio"].accepts("di"));
        assert_eq!(c.default_character.as_deref(), Some("bob"));
        for (tables, key, says) in [
            (
                "[characters.duo]\nconfig = \"casts/duo.toml\"\n[characters.ann]\n",
                "characters.duo.cast.members",
                "also configured as [characters.ann]",
            ),
            (
                "[characters.duo]\nconfig = \"casts/duo.toml\"\n[characters.pair]\n\
                 [characters.pair.cast]\nmembers = [\"bob\"]\n",
                "characters.pair.cast.members",
                "also a member of the cast \"duo\"",
            ),
            (
                "[characters.duo]\n[characters.duo.cast]\nmembers = [\"duo\"]\n",
                "characters.duo.cast.members",
                "also configured",
            ),
            (
                "default_character = \"duo\"\n[characters.duo]\nconfig = \"casts/duo.toml\"\n",
                "default_character",
                "give one of ann, bob",
            ),
            (
                "[characters.duo]\n[characters.duo.cast]\nmembers = []\n",
                "characters.duo",
                "1 to",
            ),
        ] {
            let e = load(tables).unwrap_err().to_string();
            assert!(
                e.contains(key) && e.contains(says) && e.contains("daemon.toml"),
                "{tables}: {e}"
            );
        }
    }
}
