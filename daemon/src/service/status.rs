//! The daemon's status: queue depth by kind and state, models per character, shots, drops waiting
//! for a model, last errors. `GET /status` answers it as JSON; `audio2rig status` prints the same
//! for a person (from the running daemon's API, or from the database when it is not running).

use std::collections::BTreeMap;
use std::time::Duration;

use audio2rig_jobs::{Hosts, JobFilter, JobKind, JobState, ModelState, ModelStore, Queue, Shots};
use serde::{Deserialize, Serialize};

use audio2rig_core::character::Character;
use audio2rig_core::manner_check::MannerDoubt;

use crate::service::jobs::train::{MemberData, TrainedOn};
use crate::service::state::{Handle, RecentError};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StatusReport {
    /// Present when the report comes from the running daemon.
    pub daemon: Option<DaemonInfo>,
    pub queue: QueueStatus,
    pub models: Vec<CharacterModels>,
    /// character -> shot status -> count.
    pub shots: BTreeMap<String, BTreeMap<String, u64>>,
    pub waiting_drops: Vec<WaitingDrop>,
    pub last_errors: Vec<RecentError>,
    /// Every daemon on this database (running, or stopped within the last hour), with the jobs
    /// it holds.
    #[serde(default)]
    pub hosts: Vec<HostStatus>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HostStatus {
    pub id: String,
    pub hostname: String,
    pub pid: u32,
    pub role: String,
    pub kinds: Vec<String>,
    pub api: Option<String>,
    /// RFC 3339.
    pub heartbeat_at: String,
    pub seconds_since_heartbeat: f64,
    pub stopped: bool,
    /// The running jobs whose lease one of its workers holds: `<kind> <id>`.
    pub jobs: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DaemonInfo {
    pub pid: u32,
    pub started_at: String,
    pub uptime_seconds: u64,
    pub roots: Vec<String>,
    pub watcher: String,
    pub api: Option<String>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct QueueStatus {
    /// kind -> {pending, running} -> jobs.
    pub depth: BTreeMap<String, BTreeMap<String, u64>>,
    /// state -> jobs, every kind.
    pub totals: BTreeMap<String, u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CharacterModels {
    pub character: String,
    pub active_version: Option<u32>,
    pub active_skill: Option<f64>,
    pub latest_version: Option<u32>,
    pub versions: usize,
    pub rejected: usize,
    /// A cast's members (one model keys them all; their shots are the cast's data).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<String>,
    /// A cast by manner's manners, the default first (one character's shots, told apart by
    /// their publishes' `manner`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub manners: Vec<String>,
    /// The newest model's data per member of a cast (and per manner).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub member_data: BTreeMap<String, MemberData>,
    /// Why the character's latest training died, when it did (it is retried at the next
    /// publish, the next start and every night).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_error: Option<String>,
    /// What the newest model's data was too little for (shots, minutes of audio, channels that
    /// move in too few shots; docs/character.md).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub data_warnings: Vec<String>,
    /// The newest model's shots whose curves move like another manner than they trained as
    /// (docs/character.md, "Manners"; the Maya publish window shows its shot's).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub manner_doubts: Vec<MannerDoubt>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WaitingDrop {
    pub wav: String,
    pub character: String,
}

/// Builds the report from the database, plus the running daemon's memory when given.
pub async fn build(
    queue: &Queue,
    models: &ModelStore,
    shots: &Shots,
    hosts: &Hosts,
    characters: &BTreeMap<String, Character>,
    live: Option<&Handle>,
) -> audio2rig_jobs::Result<StatusReport> {
    let depth = queue_depth(queue).await?;
    let hosts = host_statuses(queue, hosts).await?;
    let totals = queue
        .counts()
        .await?
        .into_iter()
        .map(|(s, n)| (s.as_str().to_string(), n))
        .collect();
    let mut per_character = character_models(models, characters).await?;
    add_training_errors(queue, &mut per_character).await?;
    let shot_counts = shot_counts(shots).await?;
    let last_errors = last_errors(queue, live).await?;
    let daemon = live.map(daemon_info);
    let waiting_drops = live
        .map(|h| {
            h.waiting_drops()
                .into_iter()
                .map(|(wav, character)| WaitingDrop {
                    wav: wav.display().to_string(),
                    character,
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(StatusReport {
        daemon,
        queue: QueueStatus { depth, totals },
        models: per_character.into_values().collect(),
        shots: shot_counts,
        waiting_drops,
        last_errors,
        hosts,
    })
}

/// Kind -> {pending, running} -> jobs, every kind and both states (0 when none).
async fn queue_depth(
    queue: &Queue,
) -> audio2rig_jobs::Result<BTreeMap<String, BTreeMap<String, u64>>> {
    let mut depth = BTreeMap::new();
    let by_kind = queue.counts_by_kind().await?;
    for kind in [JobKind::INFER, JobKind::INGEST, JobKind::TRAIN] {
        let mut by_state = BTreeMap::new();
        for state in [JobState::Pending, JobState::Running] {
            let n = by_kind
                .get(&(kind.as_str().to_string(), state))
                .copied()
                .unwrap_or(0);
            by_state.insert(state.as_str().to_string(), n);
        }
        depth.insert(kind.as_str().to_string(), by_state);
    }
    Ok(depth)
}

/// The daemons seen within the last hour, each with the running jobs it holds.
async fn host_statuses(queue: &Queue, hosts: &Hosts) -> audio2rig_jobs::Result<Vec<HostStatus>> {
    let running = queue
        .list(&JobFilter {
            state: Some(JobState::Running),
            kind: None,
            limit: 10_000,
        })
        .await?;
    let now = time::OffsetDateTime::now_utc();
    Ok(hosts
        .list(Duration::from_secs(3600))
        .await?
        .into_iter()
        .map(|host| HostStatus {
            jobs: running
                .iter()
                .filter(|j| j.lease_owner.as_deref().is_some_and(|o| host.owns(o)))
                .map(|j| format!("{} {}", j.kind, j.id))
                .collect(),
            id: host.id,
            hostname: host.hostname,
            pid: host.pid,
            role: host.role,
            kinds: host.kinds,
            api: host.api,
            heartbeat_at: host
                .heartbeat_at
                .format(&time::format_description::well_known::Rfc3339)
                .unwrap_or_default(),
            seconds_since_heartbeat: ((now - host.heartbeat_at).as_seconds_f64()).max(0.0),
            stopped: host.stopped_at.is_some(),
        })
        .collect())
}

impl CharacterModels {
    fn none(character: &str) -> Self {
        CharacterModels {
            character: character.to_string(),
            active_version: None,
            active_skill: None,
            latest_version: None,
            versions: 0,
            rejected: 0,
            members: Vec::new(),
            manners: Vec::new(),
            member_data: BTreeMap::new(),
            training_error: None,
            data_warnings: Vec::new(),
            manner_doubts: Vec::new(),
        }
    }
}

/// The models of every configured character (none yet included) and of any other in the store.
async fn character_models(
    models: &ModelStore,
    characters: &BTreeMap<String, Character>,
) -> audio2rig_jobs::Result<BTreeMap<String, CharacterModels>> {
    let mut per_character: BTreeMap<String, CharacterModels> = characters
        .iter()
        .map(|(name, c)| {
            // A cast by manner is one character's shots: its lines are the character's.
            let members = (c.cast.as_ref())
                .filter(|_| c.manners().is_none())
                .map(|cast| cast.members.clone());
            let manners = c.manners().map(|cast| {
                let mut manners = cast.members.clone();
                // The default first: `render` marks it.
                manners.sort_by_key(|m| Some(m) != cast.default.as_ref());
                manners
            });
            let models = CharacterModels {
                members: members.unwrap_or_default(),
                manners: manners.unwrap_or_default(),
                ..CharacterModels::none(name)
            };
            (name.clone(), models)
        })
        .collect();
    for m in models.list(None).await? {
        let entry = per_character
            .entry(m.character.clone())
            .or_insert_with(|| CharacterModels::none(&m.character));
        entry.versions += 1;
        if entry.latest_version.is_none_or(|v| m.version > v) {
            entry.data_warnings = TrainedOn::data_warnings_of(&m.manifest);
            entry.manner_doubts = TrainedOn::manner_doubts_of(&m.manifest);
            entry.member_data = TrainedOn::members_of(&m.manifest);
        }
        entry.latest_version = Some(entry.latest_version.unwrap_or(0).max(m.version));
        match m.state {
            ModelState::Active => {
                entry.active_version = Some(m.version);
                entry.active_skill = m.metrics.skill.is_finite().then_some(m.metrics.skill);
            }
            ModelState::Rejected => entry.rejected += 1,
            _ => {}
        }
    }
    Ok(per_character)
}

/// The newest training job of each character: dead means its training keeps failing.
async fn add_training_errors(
    queue: &Queue,
    per_character: &mut BTreeMap<String, CharacterModels>,
) -> audio2rig_jobs::Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    for job in queue
        .list(&JobFilter {
            state: None,
            kind: Some(JobKind::TRAIN),
            limit: 1000,
        })
        .await?
    {
        let Some(character) = job.payload.get("character").and_then(|c| c.as_str()) else {
            continue;
        };
        if !seen.insert(character.to_string()) {
            continue;
        }
        if job.state == JobState::Dead
            && let Some(entry) = per_character.get_mut(character)
        {
            entry.training_error = Some(format!(
                "{} (after {} attempt(s); retried at the next publish, start or night)",
                job.last_error.unwrap_or_default(),
                job.attempts
            ));
        }
    }
    Ok(())
}

/// Character -> shot status -> count.
async fn shot_counts(
    shots: &Shots,
) -> audio2rig_jobs::Result<BTreeMap<String, BTreeMap<String, u64>>> {
    let mut shot_counts: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    for s in shots.list(None, None).await? {
        *shot_counts
            .entry(s.character)
            .or_default()
            .entry(s.status.as_str().to_string())
            .or_default() += 1;
    }
    Ok(shot_counts)
}

/// The running daemon's recent errors, then the last dead jobs: 20 at most.
async fn last_errors(
    queue: &Queue,
    live: Option<&Handle>,
) -> audio2rig_jobs::Result<Vec<RecentError>> {
    let mut last_errors: Vec<RecentError> = live.map(|h| h.recent_errors()).unwrap_or_default();
    for job in queue
        .list(&JobFilter {
            state: Some(JobState::Dead),
            kind: None,
            limit: 10,
        })
        .await?
    {
        last_errors.push(RecentError {
            at: job
                .finished_at
                .unwrap_or(job.updated_at)
                .format(&time::format_description::well_known::Rfc3339)
                .unwrap_or_default(),
            what: format!("{} job {}", job.kind, job.id),
            path: job
                .payload
                .get("wav")
                .or_else(|| job.payload.get("path"))
                .and_then(|v| v.as_str())
                .map(String::from),
            message: job.last_error.unwrap_or_default(),
        });
    }
    last_errors.truncate(20);
    Ok(last_errors)
}

fn daemon_info(h: &Handle) -> DaemonInfo {
    DaemonInfo {
        pid: std::process::id(),
        started_at: audio2rig_core::formats::publish::rfc3339_utc(h.started_at),
        uptime_seconds: h.started_at.elapsed().map(|d| d.as_secs()).unwrap_or(0),
        roots: h
            .config
            .roots
            .iter()
            .map(|r| r.display().to_string())
            .collect(),
        watcher: format!("{:?}", h.config.watcher),
        api: h.api_address().map(|a| a.to_string()),
    }
}

/// The running daemon's report.
pub async fn of_daemon(h: &Handle) -> audio2rig_jobs::Result<StatusReport> {
    build(
        &h.queue,
        &h.models,
        &h.shots,
        &h.hosts,
        &h.config.characters,
        Some(h),
    )
    .await
}

/// For a person at a terminal.
pub fn render(r: &StatusReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    match &r.daemon {
        Some(d) => {
            let _ = writeln!(
                out,
                "daemon: running (pid {}, up {}s), watching {} with {}{}",
                d.pid,
                d.uptime_seconds,
                d.roots.join(", "),
                d.watcher,
                d.api
                    .as_ref()
                    .map(|a| format!(", API http://{a}"))
                    .unwrap_or_default()
            );
        }
        None => {
            let _ = writeln!(
                out,
                "daemon: not running (this status is from the database)"
            );
        }
    }
    if !r.hosts.is_empty() {
        let _ = writeln!(out, "\nhosts");
        for host in &r.hosts {
            let state = if host.stopped {
                "stopped".to_string()
            } else {
                format!("heartbeat {:.1}s ago", host.seconds_since_heartbeat)
            };
            let jobs = if host.jobs.is_empty() {
                "no jobs".to_string()
            } else {
                host.jobs.join(", ")
            };
            let _ = writeln!(
                out,
                "  {:<28} {:<5} {:<20} {state}; {jobs}",
                host.id,
                host.role,
                host.kinds.join(",")
            );
        }
    }
    let _ = writeln!(out, "\nqueue          pending  running");
    for (kind, states) in &r.queue.depth {
        let _ = writeln!(
            out,
            "  {kind:<12} {:>7}  {:>7}",
            states.get("pending").copied().unwrap_or(0),
            states.get("running").copied().unwrap_or(0)
        );
    }
    let totals: Vec<String> = r
        .queue
        .totals
        .iter()
        .map(|(s, n)| format!("{s} {n}"))
        .collect();
    let _ = writeln!(out, "  all jobs: {}", totals.join(", "));
    render_models(&mut out, r);
    if !r.waiting_drops.is_empty() {
        let _ = writeln!(
            out,
            "\ndrops waiting for a model: {}",
            r.waiting_drops.len()
        );
        for w in r.waiting_drops.iter().take(10) {
            let _ = writeln!(out, "  {} ({})", w.wav, w.character);
        }
    }
    let _ = writeln!(out, "\nlast errors");
    if r.last_errors.is_empty() {
        let _ = writeln!(out, "  none");
    }
    for e in r.last_errors.iter().take(10) {
        let _ = writeln!(
            out,
            "  {} {}{}: {}",
            e.at,
            e.what,
            e.path.as_ref().map(|p| format!(" {p}")).unwrap_or_default(),
            e.message
        );
    }
    out
}

/// The models section of [`render`]: a line per character, a cast with a line per member.
fn render_models(out: &mut String, r: &StatusReport) {
    use std::fmt::Write as _;
    let _ = writeln!(out, "\nmodels");
    if r.models.is_empty() {
        let _ = writeln!(out, "  (no characters)");
    }
    for m in &r.models {
        let active = match (m.active_version, m.active_skill) {
            (Some(v), Some(s)) => format!("v{v} active (skill {s:.3})"),
            (Some(v), None) => format!("v{v} active"),
            (None, _) => "no active model".into(),
        };
        let shots_of = |character: &str| {
            r.shots
                .get(character)
                .map(|s| {
                    s.iter()
                        .map(|(k, n)| format!("{n} {k}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_else(|| "no shots".into())
        };
        if m.members.is_empty() {
            let _ = writeln!(
                out,
                "  {:<16} {active}; {} version(s), {} rejected; shots: {}",
                m.character,
                m.versions,
                m.rejected,
                shots_of(&m.character)
            );
        } else {
            // A cast: one model, and each member's shots on a line of its own.
            let _ = writeln!(
                out,
                "  {:<16} cast of {}: {active}; {} version(s), {} rejected",
                m.character,
                m.members.join(", "),
                m.versions,
                m.rejected
            );
            for member in &m.members {
                let _ = writeln!(out, "    {member:<14} shots: {}", shots_of(member));
            }
        }
        for line in manner_lines(m) {
            let _ = writeln!(out, "{line}");
        }
        if let Some(e) = &m.training_error {
            let _ = writeln!(out, "  {:<16} training failed: {e}", "");
        }
        for w in &m.data_warnings {
            let _ = writeln!(out, "  {:<16} warning: {w}", "");
        }
        for d in &m.manner_doubts {
            let _ = writeln!(out, "  {:<16} manner doubt: {d}", "");
        }
    }
}

/// A cast by manner's lines: each manner's shots in the newest model, the default first (the
/// database does not know a shot's manner).
fn manner_lines(m: &CharacterModels) -> Vec<String> {
    let line = |(i, manner): (usize, &String)| {
        let name = if i == 0 {
            format!("{manner} (default)")
        } else {
            manner.clone()
        };
        let data = match (m.member_data.get(manner), m.latest_version) {
            (Some(d), Some(v)) => format!(
                "{} shot(s), {:.1} min of audio in v{v}",
                d.shots, d.audio_minutes
            ),
            // Models trained before the manifest recorded its members say nothing.
            (None, Some(v)) if m.member_data.is_empty() => format!("not recorded in v{v}"),
            (None, Some(v)) => format!("no shots in v{v}"),
            (_, None) => "no model yet".into(),
        };
        format!("    {name:<14} {data}")
    };
    m.manners.iter().enumerate().map(line).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cast_by_manner_lists_each_manner_and_says_what_its_model_does_not_record() {
        let mut m = CharacterModels {
            manners: vec!["pucker".into(), "oh".into()],
            ..CharacterModels::none("shirley")
        };
        assert_eq!(
            manner_lines(&m),
            [
                "    pucker (default) no model yet",
                "    oh             no model yet"
            ]
        );
        m.latest_version = Some(3);
        assert_eq!(
            manner_lines(&m),
            [
                "    pucker (default) not recorded in v3",
                "    oh             not recorded in v3"
            ]
        );
        let data = MemberData {
            shots: 3,
            audio_minutes: 5.56,
        };
        m.member_data.insert("pucker".into(), data);
        assert_eq!(
            manner_lines(&m),
            [
                "    pucker (default) 3 shot(s), 5.6 min of audio in v3",
                "    oh             no shots in v3"
            ]
        );
        assert!(manner_lines(&CharacterModels::none("sam")).is_empty());
    }

    #[test]
    fn the_newest_models_manner_doubts_are_listed_under_the_character() {
        let doubt = MannerDoubt {
            take: "sq010/sh020/shirley/v002".into(),
            manner: "pucker".into(),
            named: true,
            like: "oh".into(),
            distance: 1.25,
            like_distance: 0.17,
            channels: Vec::new(),
        };
        let report = |doubts: Vec<MannerDoubt>| StatusReport {
            daemon: None,
            queue: QueueStatus::default(),
            models: vec![CharacterModels {
                manner_doubts: doubts,
                ..CharacterModels::none("shirley")
            }],
            shots: BTreeMap::new(),
            waiting_drops: Vec::new(),
            last_errors: Vec::new(),
            hosts: Vec::new(),
        };
        let text = render(&report(vec![doubt.clone()]));
        let line = format!("  {:<16} manner doubt: {doubt}\n", "");
        assert!(text.contains(&line), "{line:?} in\n{text}");
        assert!(!render(&report(Vec::new())).contains("manner doubt"));
    }
}
