//! Opening the database, deliberately: a SQLite file (WAL, one writer connection, busy timeout,
//! foreign keys) or a PostgreSQL server (`postgres://...`, a pool), then the embedded migrations
//! of that backend. Every query goes through sqlx's `Any` driver, so the queue and the stores are
//! written once; where the two dialects differ, [`Db::pick`] chooses between two statements.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::AnyPool;
use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::migrate::Migrator;
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{Any, ConnectOptions, Executor, Transaction};
use time::OffsetDateTime;

use crate::error::{Error, Result};

/// The SQLite schema, embedded at compile time from `migrations/sqlite/`.
pub static MIGRATOR: Migrator = sqlx::migrate!("../migrations/sqlite");
/// The PostgreSQL schema (the same versions, in PostgreSQL's types), from `migrations/postgres/`.
pub static PG_MIGRATOR: Migrator = sqlx::migrate!("../migrations/postgres");

/// Which database a [`Db`] is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// Where the database is: a SQLite file, or a PostgreSQL URL (`postgres://` or `postgresql://`).
#[derive(Clone, PartialEq, Eq)]
pub enum Location {
    Sqlite(PathBuf),
    Postgres(String),
}

impl Location {
    /// A `postgres://` or `postgresql://` URL is a server; anything else a SQLite file.
    pub fn parse(text: &str) -> Location {
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            Location::Postgres(text.to_owned())
        } else {
            Location::Sqlite(PathBuf::from(text))
        }
    }

    pub fn backend(&self) -> Backend {
        match self {
            Location::Sqlite(_) => Backend::Sqlite,
            Location::Postgres(_) => Backend::Postgres,
        }
    }

    /// The SQLite file, if it is one.
    pub fn file(&self) -> Option<&Path> {
        match self {
            Location::Sqlite(p) => Some(p),
            Location::Postgres(_) => None,
        }
    }

    /// For messages and logs: the file, or the URL without its password.
    pub fn display_name(&self) -> String {
        match self {
            Location::Sqlite(p) => p.display().to_string(),
            Location::Postgres(url) => redact(url),
        }
    }

    /// As a path, for errors that name the database (a URL shows without its password).
    fn as_path(&self) -> PathBuf {
        PathBuf::from(self.display_name())
    }
}

impl From<&Path> for Location {
    fn from(p: &Path) -> Self {
        Location::parse(&p.to_string_lossy())
    }
}

impl From<PathBuf> for Location {
    fn from(p: PathBuf) -> Self {
        Location::from(p.as_path())
    }
}

impl From<&PathBuf> for Location {
    fn from(p: &PathBuf) -> Self {
        Location::from(p.as_path())
    }
}

impl From<&str> for Location {
    fn from(s: &str) -> Self {
        Location::parse(s)
    }
}

impl From<&String> for Location {
    fn from(s: &String) -> Self {
        Location::parse(s)
    }
}

impl From<&Location> for Location {
    fn from(l: &Location) -> Self {
        l.clone()
    }
}

// The password stays out of debug output.
impl std::fmt::Debug for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.display_name())
    }
}

/// `postgres://user:secret@host/db` -> `postgres://user:***@host/db`.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let (auth, host) = match rest.rsplit_once('@') {
        Some((auth, host)) => (auth, host),
        None => return url.to_owned(),
    };
    match auth.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_owned(),
    }
}

/// How to open the database.
#[derive(Debug, Clone)]
pub struct DbOptions {
    /// How long a statement waits for another connection's write lock before failing (SQLite).
    pub busy_timeout: Duration,
    /// Read-only connections for listings, beside the single writer (SQLite).
    pub readers: u32,
    /// Connections to a PostgreSQL server (shared by the queue, the stores and the listings).
    pub pg_connections: u32,
    /// Create the file when it does not exist (the daemon does; the CLI does not, so a mistyped
    /// path is an error instead of an empty database). A PostgreSQL database must exist.
    pub create_if_missing: bool,
    /// Run `PRAGMA quick_check` before anything else and refuse a damaged file (the daemon
    /// does: it must not run on, and write to, a corrupt database). SQLite only.
    pub quick_check: bool,
}

impl Default for DbOptions {
    fn default() -> Self {
        Self {
            busy_timeout: Duration::from_secs(10),
            readers: 4,
            pg_connections: 24,
            create_if_missing: true,
            quick_check: false,
        }
    }
}

/// What a write transaction must be serialised with, beyond the rows it touches. SQLite has one
/// writer at a time anyway (`BEGIN IMMEDIATE`); on PostgreSQL, a read-then-write that row locks
/// cannot guard (the next model version, a per-kind concurrency count) takes a transaction-scoped
/// advisory lock of its scope.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Serial {
    /// Row locks (`FOR UPDATE`) and fenced updates suffice.
    Rows,
    /// Claims that may take a kind with a concurrency limit.
    LimitedClaims,
    /// The model store's versions and states.
    Models,
    /// The shot records (a new version supersedes the older ones).
    Shots,
}

impl Serial {
    fn key(self) -> Option<i64> {
        // Arbitrary constants, ours alone ("a2r" and a number).
        match self {
            Serial::Rows => None,
            Serial::LimitedClaims => Some(0x6132_7200_0001),
            Serial::Models => Some(0x6132_7200_0002),
            Serial::Shots => Some(0x6132_7200_0003),
        }
    }
}

/// The open database. Cheap to clone.
///
/// SQLite: one writer connection (SQLite allows one writer at a time anyway; queueing in the pool
/// is cheaper than spinning on `SQLITE_BUSY`) and a few readers. PostgreSQL: one pool for both.
#[derive(Clone)]
pub struct Db {
    location: Arc<Location>,
    writer: AnyPool,
    reader: AnyPool,
}

impl std::fmt::Debug for Db {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Db")
            .field("location", &self.location)
            .finish()
    }
}

impl Db {
    /// Opens (creating a SQLite file if needed) and migrates the database at `location`: a file
    /// path, or a `postgres://` URL.
    pub async fn open(location: impl Into<Location>) -> Result<Self> {
        Self::open_with(location, DbOptions::default()).await
    }

    pub async fn open_with(location: impl Into<Location>, options: DbOptions) -> Result<Self> {
        sqlx::any::install_default_drivers();
        let location = location.into();
        let (writer, reader) = match &location {
            Location::Sqlite(path) => open_sqlite(path, &options).await?,
            Location::Postgres(url) => {
                let pool = open_postgres(url, &options)
                    .await
                    .map_err(|source| Error::Open {
                        path: location.as_path(),
                        source,
                    })?;
                (pool.clone(), pool)
            }
        };
        let db = Self {
            location: Arc::new(location),
            writer,
            reader,
        };
        db.check_not_newer().await?;
        db.migrate().await?;
        Ok(db)
    }

    /// The SQLite file, or for PostgreSQL the URL without its password (as a path, for messages).
    pub fn path(&self) -> PathBuf {
        self.location.as_path()
    }

    pub fn location(&self) -> &Location {
        &self.location
    }

    pub fn backend(&self) -> Backend {
        self.location.backend()
    }

    /// The statement for this backend: `[sqlite, postgres]`.
    pub(crate) fn pick(&self, sql: &[&'static str; 2]) -> &'static str {
        match self.backend() {
            Backend::Sqlite => sql[0],
            Backend::Postgres => sql[1],
        }
    }

    /// The connection(s) writes go through.
    pub(crate) fn writer(&self) -> &AnyPool {
        &self.writer
    }

    pub(crate) fn reader(&self) -> &AnyPool {
        &self.reader
    }

    /// The PostgreSQL URL, for a listener connection of its own.
    pub(crate) fn pg_url(&self) -> Option<&str> {
        match &*self.location {
            Location::Postgres(url) => Some(url),
            Location::Sqlite(_) => None,
        }
    }

    /// A write transaction. SQLite: `BEGIN IMMEDIATE` takes the write lock up front, so a
    /// read-then-write cannot be invalidated by another connection between its read and its
    /// write (a deferred transaction would fail with `SQLITE_BUSY` at its first write instead of
    /// waiting). PostgreSQL: `BEGIN`, then the advisory lock of `serial`'s scope, if any.
    pub(crate) async fn begin(&self, serial: Serial) -> Result<Transaction<'static, Any>> {
        match self.backend() {
            Backend::Sqlite => Ok(self.writer.begin_with("BEGIN IMMEDIATE").await?),
            Backend::Postgres => {
                let mut tx = self.writer.begin().await?;
                if let Some(key) = serial.key() {
                    sqlx::query("SELECT 1 FROM pg_advisory_xact_lock($1)")
                        .bind(key)
                        .execute(&mut *tx)
                        .await?;
                }
                Ok(tx)
            }
        }
    }

    /// The bytes the database occupies on disk (SQLite: main file + write-ahead log; PostgreSQL:
    /// `pg_database_size`).
    pub async fn size_on_disk(&self) -> Result<u64> {
        match &*self.location {
            Location::Sqlite(path) => {
                let mut total = 0;
                for suffix in ["", "-wal"] {
                    let mut name = path.as_os_str().to_owned();
                    name.push(suffix);
                    if let Ok(meta) = std::fs::metadata(&name) {
                        total += meta.len();
                    }
                }
                Ok(total)
            }
            Location::Postgres(_) => {
                let n: i64 = sqlx::query_scalar("SELECT pg_database_size(current_database())")
                    .fetch_one(&self.reader)
                    .await?;
                Ok(u64::try_from(n).unwrap_or(0))
            }
        }
    }

    /// Copies SQLite's write-ahead log into the main file and truncates it (PostgreSQL: nothing
    /// to do; the server checkpoints).
    pub async fn checkpoint(&self) -> Result<()> {
        if self.backend() == Backend::Sqlite {
            sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
                .execute(&self.writer)
                .await?;
        }
        Ok(())
    }

    /// Gives the pages freed by deleted bundles back to the file system (SQLite's
    /// `auto_vacuum = incremental`; PostgreSQL's autovacuum does this itself).
    pub(crate) async fn reclaim_space(&self) -> Result<()> {
        if self.backend() == Backend::Sqlite {
            sqlx::query("PRAGMA incremental_vacuum")
                .execute(&self.writer)
                .await?;
        }
        Ok(())
    }

    /// Closes all connections (SQLite's WAL is checkpointed by the last one).
    pub async fn close(&self) {
        self.reader.close().await;
        self.writer.close().await;
    }

    /// Refuses a database that a newer (or different) build has migrated: running old code on a
    /// newer schema could silently corrupt it.
    async fn check_not_newer(&self) -> Result<()> {
        let has_table: Option<String> = sqlx::query_scalar(self.pick(&[
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name = '_sqlx_migrations'",
            "SELECT table_name::text FROM information_schema.tables \
             WHERE table_schema = current_schema() AND table_name = '_sqlx_migrations'",
        ]))
        .fetch_optional(&self.writer)
        .await?;
        if has_table.is_none() {
            return Ok(());
        }
        let applied: Vec<i64> =
            sqlx::query_scalar("SELECT version FROM _sqlx_migrations ORDER BY version DESC")
                .fetch_all(&self.writer)
                .await?;
        let migrator = self.migrator();
        let latest = latest_schema_version();
        for version in applied {
            if version > latest {
                return Err(Error::DatabaseTooNew {
                    path: self.path(),
                    version,
                    latest,
                });
            }
            if !migrator.version_exists(version) {
                return Err(Error::UnknownMigration {
                    path: self.path(),
                    version,
                });
            }
        }
        Ok(())
    }

    fn migrator(&self) -> &'static Migrator {
        match self.backend() {
            Backend::Sqlite => &MIGRATOR,
            Backend::Postgres => &PG_MIGRATOR,
        }
    }

    async fn migrate(&self) -> Result<()> {
        let migrator = self.migrator();
        match migrator.run(&self.writer).await {
            Ok(()) => Ok(()),
            Err(source) => {
                // Two processes starting on a fresh SQLite file race to apply the same migration;
                // the loser's CREATE TABLE fails. If everything is applied now, that is fine.
                // (PostgreSQL's migrator holds an advisory lock meanwhile.)
                let applied: Vec<i64> =
                    sqlx::query_scalar("SELECT version FROM _sqlx_migrations WHERE success")
                        .fetch_all(&self.writer)
                        .await
                        .unwrap_or_default();
                if migrator.iter().all(|m| applied.contains(&m.version)) {
                    Ok(())
                } else {
                    Err(Error::Migrate {
                        path: self.path(),
                        source,
                    })
                }
            }
        }
    }
}

async fn open_sqlite(path: &Path, options: &DbOptions) -> Result<(AnyPool, AnyPool)> {
    let open_err = |source| Error::Open {
        path: path.to_path_buf(),
        source,
    };
    let url = |o: SqliteConnectOptions| AnyConnectOptions::from_url(&o.to_url_lossy());
    let writer_url = url(SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(options.create_if_missing))
    .map_err(open_err)?;
    let reader_url =
        url(SqliteConnectOptions::new().filename(path).read_only(true)).map_err(open_err)?;
    // Per connection (the Any driver takes only a URL): foreign keys, a busy timeout, NORMAL
    // sync (a power cut can lose the last transactions but never corrupt the file).
    let per_connection: Arc<str> = format!(
        "PRAGMA foreign_keys = ON; PRAGMA busy_timeout = {}; PRAGMA synchronous = NORMAL;",
        options.busy_timeout.as_millis()
    )
    .into();
    // auto_vacuum only takes effect on a new file, before the first table: pruned bundles can
    // then be given back to the file system with `incremental_vacuum`. WAL is the file's own.
    let pragmas = per_connection.clone();
    let writer = AnyPoolOptions::new()
        .max_connections(1)
        .min_connections(1)
        .idle_timeout(None)
        .max_lifetime(None)
        .after_connect(move |conn, _| {
            let pragmas = pragmas.clone();
            Box::pin(async move {
                conn.execute("PRAGMA auto_vacuum = INCREMENTAL; PRAGMA journal_mode = WAL;")
                    .await?;
                conn.execute(sqlx::AssertSqlSafe(pragmas.to_string()))
                    .await?;
                Ok(())
            })
        })
        .connect_with(writer_url)
        .await
        .map_err(open_err)?;
    if options.quick_check {
        let problems = quick_check(&writer).await;
        if !problems.is_empty() {
            writer.close().await;
            return Err(Error::Corrupt {
                path: path.to_path_buf(),
                problems,
            });
        }
    }
    let reader = AnyPoolOptions::new()
        .max_connections(options.readers.max(1))
        .after_connect(move |conn, _| {
            let pragmas = per_connection.clone();
            Box::pin(async move {
                conn.execute(sqlx::AssertSqlSafe(pragmas.to_string()))
                    .await?;
                Ok(())
            })
        })
        .connect_with(reader_url)
        .await
        .map_err(open_err)?;
    Ok((writer, reader))
}

async fn open_postgres(url: &str, options: &DbOptions) -> Result<AnyPool, sqlx::Error> {
    AnyPoolOptions::new()
        .max_connections(options.pg_connections.max(2))
        .acquire_timeout(Duration::from_secs(30))
        .connect(url)
        .await
}

/// What `PRAGMA quick_check` finds wrong (at most ten lines; empty when the file is sound).
async fn quick_check(pool: &AnyPool) -> Vec<String> {
    match sqlx::query_scalar::<_, String>("PRAGMA quick_check(10)")
        .fetch_all(pool)
        .await
    {
        Ok(rows) if rows.len() == 1 && rows[0] == "ok" => Vec::new(),
        Ok(rows) => rows,
        Err(e) => vec![e.to_string()],
    }
}

/// An exclusive lock beside the database (`<database>.lock`, an advisory `flock`), held while
/// a daemon runs on it: a second daemon on the same database is refused, naming the first.
/// The kernel releases it when the process ends, however it ends.
#[derive(Debug)]
pub struct DbLock {
    _file: std::fs::File,
    path: PathBuf,
}

impl DbLock {
    /// Takes the lock of the database at `database`, or says who holds it.
    pub fn acquire(database: &Path) -> Result<DbLock> {
        use std::io::{Read, Seek, Write};
        let mut name = database.as_os_str().to_owned();
        name.push(".lock");
        let path = PathBuf::from(name);
        let io = |source: std::io::Error| Error::Lock {
            path: path.clone(),
            source,
        };
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                return Err(Error::InUse {
                    path: database.to_path_buf(),
                    holder: holder.trim().replace('\n', ", "),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "unknown host".into());
        let started = time::OffsetDateTime::now_utc()
            .format(&time::format_description::well_known::Rfc3339)
            .unwrap_or_default();
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        write!(
            file,
            "pid {}\nhost {host}\nsince {started}\n",
            std::process::id()
        )
        .map_err(io)?;
        Ok(DbLock { _file: file, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// What `recover` kept.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovered {
    /// table -> (rows copied, rows that could not be read).
    pub tables: Vec<(String, u64, u64)>,
}

/// Copies what can be read of a damaged database into a new one at `to` (which must not
/// exist): the schema is made fresh by the migrations, then each table's rows are copied in
/// ranges of rowids, a range that fails to read split until the unreadable rows are found and
/// skipped. The damaged file is only read from (SQLite may replay its journal into it).
pub async fn recover(from: &Path, to: &Path) -> Result<Recovered> {
    if to.exists() {
        return Err(Error::InvalidArgument(format!(
            "{} exists already; give a new file for the recovered database",
            to.display()
        )));
    }
    let new = Db::open(to).await?;
    let mut conn = new.writer.acquire().await?;
    sqlx::query("ATTACH DATABASE ? AS damaged")
        .bind(from.display().to_string())
        .execute(&mut *conn)
        .await
        .map_err(|source| Error::Open {
            path: from.to_path_buf(),
            source,
        })?;
    let mut out = Recovered::default();
    // Parents before children (foreign keys).
    for table in [
        "shots",
        "jobs",
        "job_attempts",
        "models",
        "model_bundles",
        "hosts",
    ] {
        const COLUMNS: &str = "SELECT name FROM pragma_table_info(?, ?)";
        let old: Vec<String> = sqlx::query_scalar(COLUMNS)
            .bind(table)
            .bind("damaged")
            .fetch_all(&mut *conn)
            .await
            .unwrap_or_default();
        let new_cols: Vec<String> = sqlx::query_scalar(COLUMNS)
            .bind(table)
            .bind("main")
            .fetch_all(&mut *conn)
            .await?;
        let common: Vec<String> = new_cols.into_iter().filter(|c| old.contains(c)).collect();
        if common.is_empty() {
            out.tables.push((table.to_string(), 0, 0));
            continue;
        }
        let list = common.join(", ");
        // The table is one of the names above and the columns are our schema's own: no
        // outside text reaches these statements.
        let max: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "SELECT MAX(rowid) FROM damaged.{table}"
        )))
        .fetch_one(&mut *conn)
        .await
        .ok()
        .flatten()
        .unwrap_or(0);
        let (mut copied, mut lost) = (0u64, 0u64);
        let mut ranges = vec![(1i64, max)];
        while let Some((a, b)) = ranges.pop() {
            if a > b {
                continue;
            }
            let sql = format!(
                "INSERT OR IGNORE INTO main.{table} ({list}) SELECT {list} FROM damaged.{table} \
                 WHERE rowid BETWEEN ? AND ?"
            );
            match sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(a)
                .bind(b)
                .execute(&mut *conn)
                .await
            {
                Ok(r) => copied += r.rows_affected(),
                Err(_) if a == b => lost += 1,
                Err(_) => {
                    let mid = a + (b - a) / 2;
                    ranges.push((mid + 1, b));
                    ranges.push((a, mid));
                }
            }
        }
        out.tables.push((table.to_string(), copied, lost));
    }
    sqlx::query("DETACH DATABASE damaged")
        .execute(&mut *conn)
        .await?;
    drop(conn);
    new.checkpoint().await?;
    new.close().await;
    Ok(out)
}

/// The newest schema version this build knows.
pub fn latest_schema_version() -> i64 {
    MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0)
}

/// Milliseconds since the Unix epoch: the unit of every time column.
pub(crate) fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

pub(crate) fn duration_ms(d: Duration) -> i64 {
    i64::try_from(d.as_millis()).unwrap_or(i64::MAX)
}

pub(crate) fn to_u32(v: i64) -> u32 {
    u32::try_from(v.max(0)).unwrap_or(u32::MAX)
}

pub(crate) fn to_datetime(ms: i64) -> OffsetDateTime {
    OffsetDateTime::from_unix_timestamp_nanos(i128::from(ms) * 1_000_000)
        .unwrap_or(OffsetDateTime::UNIX_EPOCH)
}

pub(crate) fn to_json<T: serde::Serialize>(what: &'static str, value: &T) -> Result<String> {
    serde_json::to_string(value).map_err(|source| Error::Json { what, source })
}
