//! Roots are walls: every file the daemon reads and every folder it writes in is resolved
//! (symlinks and `..`) and refused unless it lies inside a configured root.
//!
//! - A file is read by its canonical path, opened with `O_NOFOLLOW` (a symlink swapped in since
//!   the check is refused) and `O_NONBLOCK` (a FIFO named like a WAV cannot block the reader),
//!   then checked again from the opened descriptor (`/proc/self/fd`): whatever was opened must be
//!   a regular file inside a root. Reads are bounded in bytes.
//! - A result folder is opened the same way and written through its descriptor (`openat`,
//!   `renameat`): a folder on the way that is replaced by a symlink after the check cannot
//!   redirect a write outside. Folders it creates are made one component at a time, each opened
//!   with `O_NOFOLLOW`.
//! - Errors name the path and what is wrong; they never carry the file's content.

use std::ffi::{CString, OsStr};
use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfineError {
    #[error(
        "{} is outside the watched roots (it resolves to {}); refused",
        path.display(),
        resolved.display()
    )]
    Outside { path: PathBuf, resolved: PathBuf },
    #[error("{}: not a regular file; refused", path.display())]
    NotAFile { path: PathBuf },
    #[error(
        "{}: {size} bytes, more than the {max} bytes allowed for {what}",
        path.display()
    )]
    TooLarge {
        path: PathBuf,
        size: u64,
        max: u64,
        what: &'static str,
    },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

impl ConfineError {
    pub fn is_not_found(&self) -> bool {
        matches!(self, ConfineError::Io { source, .. } if source.kind() == io::ErrorKind::NotFound)
    }

    /// Refused for where it is or what it is (not a passing I/O error).
    pub fn is_refusal(&self) -> bool {
        !matches!(self, ConfineError::Io { .. })
    }
}

type Result<T> = std::result::Result<T, ConfineError>;

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> ConfineError + '_ {
    move |source| ConfineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The index of the root `path` (canonical) lies in.
pub fn root_of(roots: &[PathBuf], path: &Path) -> Option<usize> {
    roots.iter().position(|r| path.starts_with(r))
}

/// `path` resolved (it must exist) and inside a root: (root index, canonical path).
pub fn resolve(roots: &[PathBuf], path: &Path) -> Result<(usize, PathBuf)> {
    let resolved = std::fs::canonicalize(path).map_err(io_err(path))?;
    match root_of(roots, &resolved) {
        Some(i) => Ok((i, resolved)),
        None => Err(ConfineError::Outside {
            path: path.to_path_buf(),
            resolved,
        }),
    }
}

/// Where an open descriptor really is (Linux: `/proc/self/fd`; elsewhere the path it was opened
/// by, checked before the open).
fn real_path(file: &File, opened: &Path) -> PathBuf {
    std::fs::read_link(format!("/proc/self/fd/{}", file.as_raw_fd()))
        .unwrap_or_else(|_| opened.to_path_buf())
}

fn check_opened(roots: &[PathBuf], file: &File, path: &Path, opened: &Path) -> Result<()> {
    let real = real_path(file, opened);
    if root_of(roots, &real).is_none() {
        return Err(ConfineError::Outside {
            path: path.to_path_buf(),
            resolved: real,
        });
    }
    Ok(())
}

fn open_nofollow(path: &Path, flags: i32) -> io::Result<File> {
    std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK | flags)
        .open(path)
}

/// Reads a whole regular file inside the roots, at most `max` bytes (`what` names the limit in
/// the error).
pub fn read_file(roots: &[PathBuf], path: &Path, max: u64, what: &'static str) -> Result<Vec<u8>> {
    let (_, resolved) = resolve(roots, path)?;
    let file = open_nofollow(&resolved, 0).map_err(|e| refuse_link(path, e))?;
    check_opened(roots, &file, path, &resolved)?;
    read_bounded(file, path, max, what)
}

fn refuse_link(path: &Path, e: io::Error) -> ConfineError {
    if e.raw_os_error() == Some(libc::ELOOP) {
        // Swapped for a symlink between the check and the open.
        ConfineError::NotAFile {
            path: path.to_path_buf(),
        }
    } else {
        io_err(path)(e)
    }
}

fn read_bounded(file: File, path: &Path, max: u64, what: &'static str) -> Result<Vec<u8>> {
    let meta = file.metadata().map_err(io_err(path))?;
    if !meta.is_file() {
        return Err(ConfineError::NotAFile {
            path: path.to_path_buf(),
        });
    }
    let too_large = |size| ConfineError::TooLarge {
        path: path.to_path_buf(),
        size,
        max,
        what,
    };
    if meta.len() > max {
        return Err(too_large(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // Growing while read: bounded all the same.
    file.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(io_err(path))?;
    if bytes.len() as u64 > max {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Checks that an existing file or folder resolves inside the roots (for readers that open it
/// themselves, such as the learning core's publish loader).
pub fn check_inside(roots: &[PathBuf], path: &Path) -> Result<()> {
    resolve(roots, path).map(drop)
}

/// A publish version folder and every file its publish.json names resolve inside the roots.
pub fn check_publish(
    roots: &[PathBuf],
    dir: &Path,
    publish: &audio2rig_core::formats::publish::Publish,
) -> Result<()> {
    check_inside(roots, dir)?;
    check_inside(roots, &dir.join("publish.json"))?;
    let names = publish
        .files
        .keys()
        .map(String::as_str)
        .chain(std::iter::once(publish.anim.as_str()))
        .chain(publish.audio.as_deref());
    for name in names {
        match check_inside(roots, &dir.join(name)) {
            Err(e) if e.is_not_found() => {} // the hash check names a missing file
            other => other?,
        }
    }
    Ok(())
}

/// A folder inside the roots, opened: files are written and read through its descriptor.
#[derive(Debug)]
pub struct Dir {
    file: File,
    path: PathBuf,
}

fn cstr(name: &OsStr) -> io::Result<CString> {
    CString::new(name.as_bytes()).map_err(|_| io::Error::from(io::ErrorKind::InvalidInput))
}

/// One plain file name (no separators, not `.` or `..`).
fn plain(name: &str) -> io::Result<CString> {
    if name.is_empty() || name == "." || name == ".." || name.contains('/') {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{name:?} is not a plain file name"),
        ));
    }
    cstr(OsStr::new(name))
}

fn last_os_error<T>(r: libc::c_int, ok: T) -> io::Result<T> {
    if r < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(ok)
    }
}

impl Dir {
    /// Opens `dir` (creating the missing folders when `create`): its deepest existing folder
    /// must resolve inside a root, and every folder below it is made and opened without
    /// following a link.
    pub fn open(roots: &[PathBuf], dir: &Path, create: bool) -> Result<Dir> {
        let mut existing = dir.to_path_buf();
        let mut missing = Vec::new();
        while std::fs::symlink_metadata(&existing).is_err() {
            match (existing.parent(), existing.file_name()) {
                (Some(parent), Some(name)) => {
                    missing.push(name.to_os_string());
                    existing = parent.to_path_buf();
                }
                _ => break,
            }
        }
        if !missing.is_empty() && !create {
            return Err(io_err(dir)(io::Error::from(io::ErrorKind::NotFound)));
        }
        let (_, resolved) = resolve(roots, &existing).map_err(|e| match e {
            ConfineError::Outside { resolved, .. } => ConfineError::Outside {
                path: dir.to_path_buf(),
                resolved,
            },
            other => other,
        })?;
        let mut file =
            open_nofollow(&resolved, libc::O_DIRECTORY).map_err(|e| refuse_link(dir, e))?;
        check_opened(roots, &file, dir, &resolved)?;
        for name in missing.iter().rev() {
            if Path::new(name).components().next() != Some(Component::Normal(name)) {
                return Err(io_err(dir)(io::Error::from(io::ErrorKind::InvalidInput)));
            }
            let c = cstr(name).map_err(io_err(dir))?;
            // SAFETY: a valid descriptor and a NUL-terminated name.
            let r = unsafe { libc::mkdirat(file.as_raw_fd(), c.as_ptr(), 0o777) };
            if r < 0 {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::AlreadyExists {
                    return Err(io_err(dir)(e));
                }
            }
            // SAFETY: as above; the returned descriptor is owned by the File.
            let fd = unsafe {
                libc::openat(
                    file.as_raw_fd(),
                    c.as_ptr(),
                    libc::O_RDONLY | libc::O_DIRECTORY | libc::O_NOFOLLOW | libc::O_CLOEXEC,
                )
            };
            let fd = last_os_error(fd, fd).map_err(|e| refuse_link(dir, e))?;
            // SAFETY: `fd` was just opened and is owned by nobody else.
            file = unsafe { File::from_raw_fd(fd) };
        }
        Ok(Dir {
            file,
            path: dir.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn open_at(&self, name: &str, flags: i32, mode: libc::c_uint) -> io::Result<File> {
        let c = plain(name)?;
        // SAFETY: a valid descriptor and a NUL-terminated name; the result is owned by the File.
        let fd = unsafe {
            libc::openat(
                self.file.as_raw_fd(),
                c.as_ptr(),
                flags | libc::O_NOFOLLOW | libc::O_CLOEXEC,
                mode,
            )
        };
        let fd = last_os_error(fd, fd)?;
        // SAFETY: `fd` was just opened and is owned by nobody else.
        Ok(unsafe { File::from_raw_fd(fd) })
    }

    /// Reads a regular file of this folder, at most `max` bytes.
    pub fn read(&self, name: &str, max: u64, what: &'static str) -> Result<Vec<u8>> {
        let path = self.path.join(name);
        let file = self
            .open_at(name, libc::O_RDONLY | libc::O_NONBLOCK, 0)
            .map_err(|e| refuse_link(&path, e))?;
        read_bounded(file, &path, max, what)
    }

    /// Whether a name of this folder exists (a link counts, and is not followed).
    pub fn exists(&self, name: &str) -> bool {
        let Ok(c) = plain(name) else { return false };
        // SAFETY: a valid descriptor, a NUL-terminated name and a zeroed stat buffer.
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        let r = unsafe {
            libc::fstatat(
                self.file.as_raw_fd(),
                c.as_ptr(),
                &mut st,
                libc::AT_SYMLINK_NOFOLLOW,
            )
        };
        r == 0
    }

    /// The names in this folder.
    pub fn names(&self) -> Vec<String> {
        let path = format!("/proc/self/fd/{}", self.file.as_raw_fd());
        let listing = std::fs::read_dir(&path).or_else(|_| std::fs::read_dir(&self.path));
        let mut names: Vec<String> = listing
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .collect();
        names.sort();
        names
    }

    /// Writes `files` as one unit and then removes `remove`: every file goes to a temp file
    /// first (written and synced), and only when all are complete are they renamed over their
    /// names, so a full disk or a read-only folder leaves the old files as they were. A crash
    /// between the renames is repaired by running the job again (its result is recorded after
    /// them), and the daemon's startup sweep removes temp files a crash left behind.
    pub fn write_unit(&self, files: &[(&str, &[u8])], remove: &[&str]) -> io::Result<()> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let mut temps: Vec<(String, &str)> = Vec::new();
        let result = (|| {
            for (name, bytes) in files {
                plain(name)?;
                let temp = format!(
                    ".{name}.tmp-{}-{}",
                    std::process::id(),
                    COUNTER.fetch_add(1, Ordering::Relaxed)
                );
                let mut file =
                    self.open_at(&temp, libc::O_WRONLY | libc::O_CREAT | libc::O_EXCL, 0o666)?;
                temps.push((temp, name));
                file.write_all(bytes)?;
                file.sync_all()?;
            }
            for (temp, name) in &temps {
                self.rename(temp, name)?;
            }
            Ok(())
        })();
        if let Err(e) = result {
            for (temp, _) in &temps {
                let _ = self.remove(temp);
            }
            return Err(e);
        }
        for name in remove {
            match self.remove(name) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
        }
        // The renames themselves survive a crash once the folder is synced (best effort).
        let _ = self.file.sync_all();
        Ok(())
    }

    fn rename(&self, from: &str, to: &str) -> io::Result<()> {
        let (a, b) = (plain(from)?, plain(to)?);
        let fd = self.file.as_raw_fd();
        // SAFETY: valid descriptors and NUL-terminated names.
        let r = unsafe { libc::renameat(fd, a.as_ptr(), fd, b.as_ptr()) };
        last_os_error(r, ())
    }

    /// Removes a file of this folder (a link is removed, not followed).
    pub fn remove(&self, name: &str) -> io::Result<()> {
        let c = plain(name)?;
        // SAFETY: a valid descriptor and a NUL-terminated name.
        let r = unsafe { libc::unlinkat(self.file.as_raw_fd(), c.as_ptr(), 0) };
        last_os_error(r, ())
    }

    /// Removes the temp files of writes a crash interrupted (`.<name>.tmp-<pid>-<n>` of
    /// another process); returns how many.
    pub fn sweep_temps(&self) -> usize {
        let me = format!("-{}-", std::process::id());
        self.names()
            .iter()
            .filter(|n| n.starts_with('.') && n.contains(".tmp-") && !n.contains(&me))
            .filter(|n| self.remove(n).is_ok())
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;

    fn setup() -> (tempfile::TempDir, PathBuf, PathBuf) {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("root");
        let outside = tmp.path().join("outside");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::create_dir_all(&outside).unwrap();
        let root = root.canonicalize().unwrap();
        let outside = outside.canonicalize().unwrap();
        (tmp, root, outside)
    }

    #[test]
    fn reads_inside_and_refuses_links_out_fifos_and_large_files() {
        let (_tmp, root, outside) = setup();
        let roots = vec![root.clone()];
        std::fs::write(root.join("a.wav"), b"inside").unwrap();
        std::fs::write(outside.join("secret.txt"), b"TOP SECRET CONTENT").unwrap();
        assert_eq!(
            read_file(&roots, &root.join("a.wav"), 100, "x").unwrap(),
            b"inside"
        );
        // A link inside the root to a file inside it is fine.
        symlink(root.join("a.wav"), root.join("b.wav")).unwrap();
        assert_eq!(
            read_file(&roots, &root.join("b.wav"), 100, "x").unwrap(),
            b"inside"
        );
        // A link out, a .. out, a folder link out: refused, and the content never shows.
        symlink(outside.join("secret.txt"), root.join("c.wav")).unwrap();
        symlink(&outside, root.join("sub")).unwrap();
        for p in [
            root.join("c.wav"),
            root.join("../outside/secret.txt"),
            root.join("sub/secret.txt"),
        ] {
            let e = read_file(&roots, &p, 100, "x").unwrap_err();
            assert!(matches!(e, ConfineError::Outside { .. }), "{e}");
            let text = e.to_string();
            assert!(text.contains("outside the watched roots"), "{text}");
            assert!(!text.contains("SECRET CONTENT"), "{text}");
        }
        // A FIFO does not block, it is refused.
        let fifo = root.join("pipe.wav");
        let c = CString::new(fifo.as_os_str().as_bytes()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        let e = read_file(&roots, &fifo, 100, "x").unwrap_err();
        assert!(matches!(e, ConfineError::NotAFile { .. }), "{e}");
        let e = read_file(&roots, &root.join("a.wav"), 3, "a WAV").unwrap_err();
        assert!(
            e.to_string()
                .contains("6 bytes, more than the 3 bytes allowed for a WAV")
        );
        assert!(
            read_file(&roots, &root.join("nope.wav"), 3, "x")
                .unwrap_err()
                .is_not_found()
        );
    }

    #[test]
    fn writes_a_unit_inside_and_refuses_folders_that_lead_out() {
        let (_tmp, root, outside) = setup();
        let roots = vec![root.clone()];
        let out = root.join("sq/sh/audio2rig/out");
        let dir = Dir::open(&roots, &out, true).unwrap();
        dir.write_unit(&[("x.error.json", b"{}")], &[]).unwrap();
        dir.write_unit(
            &[("x.keys.json", b"k"), ("x.anim", b"a")],
            &["x.error.json"],
        )
        .unwrap();
        assert_eq!(dir.names(), ["x.anim", "x.keys.json"]);
        assert_eq!(dir.read("x.keys.json", 10, "x").unwrap(), b"k");
        // A seq, audio2rig or out folder that is a link out of the root: refused.
        for (link, target) in [("sq2", outside.clone()), ("sq/sh3", outside.clone())] {
            symlink(&target, root.join(link)).unwrap();
        }
        std::fs::create_dir_all(root.join("sq/sh4/audio2rig")).unwrap();
        symlink(&outside, root.join("sq/sh4/audio2rig/out")).unwrap();
        for dir in [
            root.join("sq2/sh/audio2rig/out"),
            root.join("sq/sh3/audio2rig/out"),
            root.join("sq/sh4/audio2rig/out"),
        ] {
            let e = Dir::open(&roots, &dir, true).unwrap_err();
            assert!(
                matches!(e, ConfineError::Outside { .. }),
                "{}: {e}",
                dir.display()
            );
        }
        assert_eq!(
            std::fs::read_dir(&outside).unwrap().count(),
            0,
            "nothing written outside"
        );
        // A result name that is a link is replaced, never written through.
        symlink(outside.join("target"), out.join("y.keys.json")).unwrap();
        dir.write_unit(&[("y.keys.json", b"new")], &[]).unwrap();
        assert!(!outside.join("target").exists());
        assert!(dir.read("y.keys.json", 10, "x").is_ok());
    }

    #[test]
    fn a_failed_unit_leaves_the_old_files() {
        let (_tmp, root, _) = setup();
        let roots = vec![root.clone()];
        let dir = Dir::open(&roots, &root.join("out"), true).unwrap();
        dir.write_unit(&[("a.keys.json", b"old"), ("a.anim", b"old")], &[])
            .unwrap();
        // The second name is not a plain name: the unit fails before any rename.
        let e = dir
            .write_unit(&[("a.keys.json", b"new"), ("../a.anim", b"new")], &[])
            .unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert_eq!(dir.read("a.keys.json", 10, "x").unwrap(), b"old");
        assert_eq!(dir.names(), ["a.anim", "a.keys.json"], "no temp file left");
    }
}
