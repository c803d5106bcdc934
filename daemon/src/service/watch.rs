//! Watching the show roots (notify), and scanning them.
//!
//! The notify callback only forwards events into a bounded tokio channel with `try_send`: it never
//! blocks the notify thread. When the channel is full the event is dropped and an overflow flag
//! is raised instead; the daemon answers an overflow (and notify's own rescan flag) with a full
//! scan, and a periodic reconciliation scan catches whatever else was missed. Scans follow the
//! folder patterns rather than walking the whole tree, so the renders and caches beside the
//! publish and drop folders cost nothing.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use notify::RecursiveMode;
use notify::event::{AccessKind, EventKind};
use tokio::sync::mpsc;

use crate::service::config::Watcher;
use crate::show::layout::{Layout, PUBLISH_FILE};

/// The log target this code had before daemon/src was split into folders (log lines stay as
/// they were).
const LOG: &str = "audio2rig_daemon::watch";

/// What the watcher reports.
#[derive(Debug)]
pub enum FsEvent {
    /// Something happened at these paths (created, written, renamed, removed).
    Changed(Vec<PathBuf>, Activity),
    /// Events were lost (the kernel queue overflowed): scan everything.
    Rescan,
    Error(WatchError),
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WatchError {
    /// inotify's errno 28 (ENOSPC): one watch per folder, and the per-user limit is reached.
    #[error(
        "cannot watch {}: the inotify watch limit is reached (one watch per folder). Raise it: \
         `sudo sysctl fs.inotify.max_user_watches=1048576` (and add it to /etc/sysctl.d/ to keep it \
         after a reboot), or set watcher.backend = \"poll\"",
        .path.display()
    )]
    TooManyWatches { path: PathBuf },
    /// inotify's errno 24 (EMFILE): too many inotify instances for this user.
    #[error(
        "cannot start watching: too many inotify instances for this user. Raise the limit: \
         `sudo sysctl fs.inotify.max_user_instances=1024` (and add it to /etc/sysctl.d/), or set \
         watcher.backend = \"poll\""
    )]
    TooManyInstances,
    #[error("cannot watch {}: {source}", .path.display())]
    Notify {
        path: PathBuf,
        #[source]
        source: notify::Error,
    },
    #[error("the watcher reported: {0}")]
    Runtime(notify::Error),
}

impl WatchError {
    fn from_notify(path: &Path, e: notify::Error) -> Self {
        match &e.kind {
            notify::ErrorKind::MaxFilesWatch => WatchError::TooManyWatches {
                path: path.to_path_buf(),
            },
            notify::ErrorKind::Io(io) if io.raw_os_error() == Some(28) => {
                WatchError::TooManyWatches {
                    path: path.to_path_buf(),
                }
            }
            notify::ErrorKind::Io(io) if io.raw_os_error() == Some(24) => {
                WatchError::TooManyInstances
            }
            _ => WatchError::Notify {
                path: path.to_path_buf(),
                source: e,
            },
        }
    }
}

/// What happened to a path, as far as the drops care.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    /// Created, renamed in, its metadata changed, or seen by a scan.
    Other,
    /// Written to: its writer may still hold it open.
    Written,
    /// Closed after writing.
    Closed,
    /// Removed or renamed away.
    Removed,
}

impl Activity {
    fn of(kind: &EventKind) -> Activity {
        use notify::event::{AccessMode, ModifyKind, RenameMode};
        match kind {
            EventKind::Modify(ModifyKind::Data(_)) => Activity::Written,
            EventKind::Access(AccessKind::Close(AccessMode::Write)) => Activity::Closed,
            EventKind::Remove(_) | EventKind::Modify(ModifyKind::Name(RenameMode::From)) => {
                Activity::Removed
            }
            _ => Activity::Other,
        }
    }
}

/// A running watcher; dropping it stops the events.
pub struct FsWatcher {
    _inner: Box<dyn notify::Watcher + Send>,
    overflow: Arc<AtomicBool>,
}

impl FsWatcher {
    /// Watches every root recursively, sending events into `tx`.
    pub fn start(
        backend: Watcher,
        roots: &[PathBuf],
        tx: mpsc::Sender<FsEvent>,
    ) -> Result<Self, WatchError> {
        let overflow = Arc::new(AtomicBool::new(false));
        let flag = overflow.clone();
        let handler = move |event: notify::Result<notify::Event>| {
            let message = match event {
                Ok(event) if event.need_rescan() => FsEvent::Rescan,
                Ok(event) => {
                    use notify::event::AccessMode;
                    if matches!(
                        event.kind,
                        EventKind::Access(
                            AccessKind::Open(_)
                                | AccessKind::Read
                                | AccessKind::Close(AccessMode::Read | AccessMode::Execute)
                        )
                    ) || event.paths.is_empty()
                    {
                        return;
                    }
                    FsEvent::Changed(event.paths, Activity::of(&event.kind))
                }
                Err(e) => FsEvent::Error(WatchError::Runtime(e)),
            };
            if tx.try_send(message).is_err() {
                // Full (or the daemon is stopping): never block notify's thread; rescan instead.
                flag.store(true, Ordering::Relaxed);
            }
        };
        // Links are not followed: a folder linked from outside is not watched through the root.
        let config = notify::Config::default().with_follow_symlinks(false);
        let mut inner: Box<dyn notify::Watcher + Send> = match backend {
            Watcher::Native => Box::new(
                <notify::RecommendedWatcher as notify::Watcher>::new(handler, config)
                    .map_err(|e| WatchError::from_notify(Path::new("(inotify)"), e))?,
            ),
            Watcher::Poll(every) => Box::new(
                notify::PollWatcher::new(
                    handler,
                    config
                        .with_poll_interval(every)
                        .with_compare_contents(false),
                )
                .map_err(|e| WatchError::from_notify(Path::new("(poll)"), e))?,
            ),
        };
        for root in roots {
            inner
                .watch(root, RecursiveMode::Recursive)
                .map_err(|e| WatchError::from_notify(root, e))?;
        }
        Ok(FsWatcher {
            _inner: inner,
            overflow,
        })
    }

    /// The flag the notify callback raises when it had to drop events (the router swaps it).
    pub fn overflow_flag(&self) -> Arc<AtomicBool> {
        self.overflow.clone()
    }
}

/// What a path is to the daemon.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// A dropped WAV (also when its settings sidecar changed).
    Drop { root: usize, wav: PathBuf },
    /// A publish version folder.
    Publish { root: usize, dir: PathBuf },
    /// A folder that may hold either (scan it: files can land before its watch does).
    Folder { root: usize, dir: PathBuf },
    /// A result file (`<name>.keys.json`, `.anim`, `.error.json`) of this drop's WAV.
    Result { root: usize, wav: PathBuf },
}

/// Classifies one changed path.
pub fn classify(layouts: &[Layout], path: &Path) -> Option<Target> {
    let (root, layout) = layouts
        .iter()
        .enumerate()
        .find(|(_, l)| path.starts_with(&l.root))?;
    let name = path.file_name()?.to_string_lossy();
    // Our own temp files (atomic writes) and hidden files.
    if name.starts_with('.') {
        return None;
    }
    if layout.parse_drop_dir(path).is_some() {
        let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase());
        match ext.as_deref() {
            Some("wav") => {
                return Some(Target::Drop {
                    root,
                    wav: path.to_path_buf(),
                });
            }
            Some("json") => {
                return Some(Target::Drop {
                    root,
                    wav: wav_of_sidecar(path),
                });
            }
            _ => {}
        }
    }
    if let Some(dir) = publish_dir_of(layout, path) {
        return Some(Target::Publish { root, dir });
    }
    if let Some(addr) = layout.parse_result_dir(path)
        && let Some(stem) = crate::show::layout::result_stem(&name)
    {
        let wav = crate::show::layout::drop_wav(&layout.drop_dir(&addr.seq, &addr.shot), stem);
        return Some(Target::Result { root, wav });
    }
    if path.is_dir() {
        return Some(Target::Folder {
            root,
            dir: path.to_path_buf(),
        });
    }
    None
}

/// The WAV a sidecar belongs to (`x.json` -> `x.wav`, or `x.WAV` when that is what exists).
fn wav_of_sidecar(json: &Path) -> PathBuf {
    crate::show::layout::existing_wav(json.with_extension("wav"))
}

/// The version folder of a path that is one, or a file directly in one.
fn publish_dir_of(layout: &Layout, path: &Path) -> Option<PathBuf> {
    layout.parse_publish_dir(path)?;
    // parse_publish_dir accepts the folder and a file one level below it.
    if layout.parse_publish_dir(path.parent()?).is_some() {
        Some(path.parent()?.to_path_buf())
    } else {
        Some(path.to_path_buf())
    }
}

/// Everything one scan found.
#[derive(Debug, Default)]
pub struct Scan {
    /// Version folders with a publish.json.
    pub publishes: Vec<(usize, PathBuf)>,
    /// WAVs in drop folders.
    pub drops: Vec<(usize, PathBuf)>,
    /// The drops with neither a key file (with its `.anim`, when asked for) nor an error file:
    /// deleted results, or a result a crash left half-written.
    pub missing_results: std::collections::HashSet<PathBuf>,
    /// Temp files of interrupted writes removed from result folders (startup scans only).
    pub swept: usize,
    /// Folders the pattern walk visited.
    pub folders: usize,
}

/// What a full scan also looks at.
#[derive(Debug, Clone, Copy, Default)]
pub struct ScanOptions {
    /// Results include the `.anim`.
    pub maya_anim: bool,
    /// Remove the temp files of interrupted writes from the result folders (at startup).
    pub sweep: bool,
}

/// A full scan of every root, following the patterns.
pub fn scan_all(layouts: &[Layout], options: ScanOptions) -> Scan {
    let mut scan = Scan::default();
    for (i, layout) in layouts.iter().enumerate() {
        let patterns = layout.patterns();
        for dir in walk_pattern(&layout.root, &patterns.publish, &mut scan.folders) {
            if dir.join(PUBLISH_FILE).is_file() && layout.parse_publish_dir(&dir).is_some() {
                scan.publishes.push((i, dir));
            }
        }
        let roots = [layout.root.clone()];
        for dir in walk_pattern(&layout.root, &patterns.drops, &mut scan.folders) {
            let Some(addr) = layout.parse_drop_dir(&dir) else {
                continue;
            };
            let wavs = wavs_in(&dir);
            let out = crate::service::confine::Dir::open(
                &roots,
                &layout.result_dir(&addr.seq, &addr.shot),
                false,
            )
            .ok();
            if options.sweep
                && let Some(out) = &out
            {
                scan.swept += out.sweep_temps();
            }
            for wav in &wavs {
                let name = crate::service::drops::drop_name(wav);
                let present = out.as_ref().is_some_and(|out| {
                    out.exists(&crate::show::layout::error_file(&name))
                        || crate::show::layout::results_complete(&name, options.maya_anim, |f| {
                            out.exists(f)
                        })
                });
                if !present {
                    scan.missing_results.insert(wav.clone());
                }
            }
            scan.drops.extend(wavs.into_iter().map(|wav| (i, wav)));
        }
    }
    scan.publishes.sort();
    scan.drops.sort();
    scan
}

/// A folder the walk may enter: a real folder, or a link to one inside the root.
fn enter(root: &Path, path: &Path) -> bool {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            std::fs::canonicalize(path).is_ok_and(|real| real.starts_with(root) && real.is_dir())
        }
        Ok(m) => m.is_dir(),
        Err(_) => false,
    }
}

/// A scan of one new folder (and everything under it, a few levels deep).
pub fn scan_folder(layouts: &[Layout], dir: &Path) -> Vec<Target> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), 0usize)];
    let mut visited = 0usize;
    while let Some((d, depth)) = stack.pop() {
        visited += 1;
        if visited > 100_000 {
            tracing::warn!(target: LOG, dir = %dir.display(), "stopped scanning a new folder after 100000 folders; the reconciliation scan covers the rest");
            break;
        }
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
            if is_dir {
                if let Some(t @ Target::Publish { .. }) = classify(layouts, &path) {
                    if path.join(PUBLISH_FILE).is_file() {
                        out.push(t);
                    }
                    continue;
                }
                if depth < 12 {
                    stack.push((path, depth + 1));
                }
            } else if let Some(t @ Target::Drop { .. }) = classify(layouts, &path) {
                if path
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("wav"))
                {
                    out.push(t);
                }
            } else if path.file_name().is_some_and(|n| n == PUBLISH_FILE)
                && let Some(t) = classify(layouts, &path)
            {
                out.push(t);
            }
        }
    }
    out.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
    out.dedup();
    out
}

/// The folders under `root` that a pattern's components lead to: literal components are joined,
/// components with placeholders list the subfolders (the caller checks the full match).
fn walk_pattern(root: &Path, pattern: &str, folders: &mut usize) -> Vec<PathBuf> {
    let mut level = vec![root.to_path_buf()];
    for component in pattern.split(['/', '\\']).filter(|c| !c.is_empty()) {
        let mut next = Vec::new();
        if component.contains('{') {
            for dir in &level {
                let Ok(entries) = std::fs::read_dir(dir) else {
                    continue;
                };
                *folders += 1;
                for entry in entries.flatten() {
                    let name = entry.file_name();
                    if name.to_string_lossy().starts_with('.') {
                        continue;
                    }
                    let path = entry.path();
                    if enter(root, &path) {
                        next.push(path);
                    }
                }
            }
        } else {
            next = level
                .iter()
                .map(|d| d.join(component))
                .filter(|d| enter(root, d))
                .collect();
        }
        level = next;
        if level.is_empty() {
            break;
        }
    }
    level
}

/// The WAVs directly in a drop folder.
pub fn wavs_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut wavs: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e.eq_ignore_ascii_case("wav"))
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                && p.is_file()
        })
        .collect();
    wavs.sort();
    wavs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classifies_drops_publishes_and_folders() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let layouts = vec![Layout::new(&root)];
        let drop = root.join("sq1/sh1/audio2rig/in/line.wav");
        assert_eq!(
            classify(&layouts, &drop),
            Some(Target::Drop {
                root: 0,
                wav: drop.clone()
            })
        );
        assert_eq!(
            classify(&layouts, &root.join("sq1/sh1/audio2rig/in/line.json")),
            Some(Target::Drop { root: 0, wav: drop })
        );
        assert_eq!(
            classify(
                &layouts,
                &root.join("sq1/sh1/audio2rig/in/.line.wav.tmp-1-2")
            ),
            None
        );
        let v = root.join("sq1/sh1/publish/anim/sam/v002");
        for p in [v.clone(), v.join("publish.json"), v.join("audio.wav")] {
            assert_eq!(
                classify(&layouts, &p),
                Some(Target::Publish {
                    root: 0,
                    dir: v.clone()
                }),
                "{}",
                p.display()
            );
        }
        assert_eq!(
            classify(&layouts, &root.join("sq1/sh1/audio2rig/out/line.keys.json")),
            Some(Target::Result {
                root: 0,
                wav: root.join("sq1/sh1/audio2rig/in/line.wav")
            })
        );
        assert_eq!(
            classify(
                &layouts,
                &root.join("sq1/sh1/audio2rig/out/.line.anim.tmp-1-2")
            ),
            None
        );
        std::fs::create_dir_all(root.join("sq1/sh2")).unwrap();
        assert!(matches!(
            classify(&layouts, &root.join("sq1/sh2")),
            Some(Target::Folder { .. })
        ));
        assert_eq!(classify(&layouts, Path::new("/elsewhere/x.wav")), None);
    }

    #[test]
    fn inotify_limits_say_which_sysctl_to_raise() {
        let p = Path::new("/show");
        let e = WatchError::from_notify(p, notify::Error::new(notify::ErrorKind::MaxFilesWatch));
        assert!(matches!(e, WatchError::TooManyWatches { .. }));
        assert!(e.to_string().contains("fs.inotify.max_user_watches"), "{e}");
        let e =
            WatchError::from_notify(p, notify::Error::io(std::io::Error::from_raw_os_error(28)));
        assert!(matches!(e, WatchError::TooManyWatches { .. }), "{e}");
        let e =
            WatchError::from_notify(p, notify::Error::io(std::io::Error::from_raw_os_error(24)));
        assert!(
            e.to_string().contains("fs.inotify.max_user_instances"),
            "{e}"
        );
        let e = WatchError::from_notify(p, notify::Error::path_not_found());
        assert!(matches!(e, WatchError::Notify { .. }));
    }

    #[test]
    fn scans_follow_the_patterns() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let layouts = vec![Layout::new(&root)];
        let v1 = root.join("sq1/sh1/publish/anim/sam/v001");
        let v2 = root.join("sq1/sh1/publish/anim/sam/v002");
        std::fs::create_dir_all(&v1).unwrap();
        std::fs::create_dir_all(&v2).unwrap();
        std::fs::write(v1.join("publish.json"), "{}").unwrap();
        let drops = root.join("sq1/sh2/audio2rig/in");
        std::fs::create_dir_all(&drops).unwrap();
        std::fs::write(drops.join("a.wav"), "x").unwrap();
        std::fs::write(drops.join("a.json"), "{}").unwrap();
        std::fs::write(drops.join(".b.wav.tmp"), "x").unwrap();
        std::fs::create_dir_all(root.join("sq1/sh1/renders/deep/er")).unwrap();
        let scan = scan_all(&layouts, ScanOptions::default());
        assert_eq!(scan.publishes, vec![(0, v1.clone())]);
        assert_eq!(scan.drops, vec![(0, drops.join("a.wav"))]);
        let found = scan_folder(&layouts, &root.join("sq1"));
        assert!(
            found.contains(&Target::Publish { root: 0, dir: v1 }),
            "{found:?}"
        );
        assert!(found.contains(&Target::Drop {
            root: 0,
            wav: drops.join("a.wav")
        }));
        assert_eq!(found.len(), 2, "{found:?}");
    }
}
