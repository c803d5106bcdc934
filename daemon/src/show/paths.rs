//! Paths across hosts: the config's `[paths]` maps the folders other hosts name to the same
//! folders as this host mounts them (`"/mnt/show" = "/Volumes/show"`), so that a job enqueued on
//! one host (its payload names the enqueuer's root, and paths relative to it) is found on another.
//! Where no prefix matches, a path is taken as it is (the same mount everywhere).

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PathMap {
    /// (their prefix, ours), longest prefix first.
    prefixes: Vec<(PathBuf, PathBuf)>,
}

impl PathMap {
    /// From the config's table; both sides must be absolute.
    pub fn new(table: &BTreeMap<PathBuf, PathBuf>) -> Result<PathMap, String> {
        let mut prefixes = Vec::new();
        for (theirs, ours) in table {
            if !theirs.is_absolute() || !ours.is_absolute() {
                return Err(format!(
                    "{} = {}: both sides must be absolute paths",
                    theirs.display(),
                    ours.display()
                ));
            }
            prefixes.push((theirs.clone(), ours.clone()));
        }
        prefixes.sort_by_key(|(t, _)| std::cmp::Reverse(t.components().count()));
        Ok(PathMap { prefixes })
    }

    /// Another host's absolute path as this host sees it.
    pub fn to_local(&self, path: &Path) -> PathBuf {
        for (theirs, ours) in &self.prefixes {
            if let Ok(rest) = path.strip_prefix(theirs) {
                return ours.join(rest);
            }
        }
        path.to_path_buf()
    }

    /// `path` under `root` when it is relative (a new payload), else mapped (an older payload's
    /// absolute path). A relative path that would climb out of its root is refused.
    pub fn resolve(&self, root: &Path, path: &Path) -> Option<PathBuf> {
        if path.is_absolute() {
            return Some(self.to_local(path));
        }
        if path
            .components()
            .any(|c| !matches!(c, Component::Normal(_)))
        {
            return None;
        }
        Some(self.to_local(root).join(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn longest_prefix_wins_and_relative_paths_join_the_mapped_root() {
        let map = PathMap::new(&BTreeMap::from([
            ("/mnt/show".into(), "/Volumes/show".into()),
            ("/mnt/show/big".into(), "/Volumes/big".into()),
        ]))
        .unwrap();
        assert_eq!(
            map.to_local(Path::new("/mnt/show/sq010/a.wav")),
            Path::new("/Volumes/show/sq010/a.wav")
        );
        assert_eq!(
            map.to_local(Path::new("/mnt/show/big/x")),
            Path::new("/Volumes/big/x")
        );
        assert_eq!(
            map.to_local(Path::new("/mnt/showroom/x")),
            Path::new("/mnt/showroom/x"),
            "a prefix is whole components"
        );
        let root = Path::new("/mnt/show");
        assert_eq!(
            map.resolve(root, Path::new("sq010/sh010/audio2rig/in/a.wav")),
            Some(PathBuf::from(
                "/Volumes/show/sq010/sh010/audio2rig/in/a.wav"
            ))
        );
        assert_eq!(map.resolve(root, Path::new("../etc/passwd")), None);
        assert!(PathMap::new(&BTreeMap::from([("rel".into(), "/x".into())])).is_err());
    }
}
