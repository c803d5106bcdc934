//! Finding published versions on disk and loading them as the learning core's takes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use audio2rig_core::audio::load_wav;
use audio2rig_core::dataset::Take;
use audio2rig_core::formats::{anim, publish};
use audio2rig_core::{Error, Result};

/// A publish version found on disk.
#[derive(Debug, Clone)]
pub struct Found {
    pub dir: PathBuf,
    pub publish: publish::Publish,
}

/// Every complete publish under `path` (a version folder itself, or any folder above them),
/// keeping only the newest version of each (seq, shot, character): a newer version supersedes an
/// older one. Folders without `publish.json` are versions still being written, and are skipped.
pub fn find_publishes(path: &Path) -> Result<Vec<Found>> {
    let mut found = Vec::new();
    collect(path, &mut found)?;
    let mut newest: BTreeMap<(String, String, String), Found> = BTreeMap::new();
    for f in found {
        let key = (
            f.publish.seq.clone(),
            f.publish.shot.clone(),
            f.publish.character.clone(),
        );
        match newest.get(&key) {
            Some(old) if old.publish.publish_version >= f.publish.publish_version => {}
            _ => {
                newest.insert(key, f);
            }
        }
    }
    Ok(newest.into_values().collect())
}

fn collect(dir: &Path, out: &mut Vec<Found>) -> Result<()> {
    let marker = dir.join("publish.json");
    if marker.is_file() {
        out.push(Found {
            dir: dir.to_path_buf(),
            publish: publish::read(&marker)?,
        });
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect();
    dirs.sort();
    for d in dirs {
        collect(&d, out)?;
    }
    Ok(())
}

/// Loads a publish version: checks the files against their hashes, reads the animation and the
/// audio, and checks that their frame ranges agree.
pub fn load(found: &Found) -> Result<Take> {
    let p = &found.publish;
    p.verify_files(&found.dir)?;
    let anim_path = found.dir.join(&p.anim);
    let anim = anim::read(&anim_path)?;
    let audio = match &p.audio {
        Some(name) => {
            let path = found.dir.join(name);
            let audio = load_wav(&path)?;
            publish::check_audio_range(
                &anim,
                p.audio_start_frame,
                audio.duration_seconds(),
                &anim_path,
            )?;
            Some(audio)
        }
        None => None,
    };
    let mut take = Take::new(
        take_name(p),
        &anim,
        audio.as_ref(),
        p.audio_start_frame,
        p.emotion.clone(),
    )?;
    take.character = p.character.clone();
    take.manner = p.manner.clone();
    Ok(take)
}

/// The name a publish's take goes by in logs and reports: `seq/shot/character/vNNN`.
pub fn take_name(p: &publish::Publish) -> String {
    format!(
        "{}/{}/{}/v{:03}",
        p.seq, p.shot, p.character, p.publish_version
    )
}

/// Finds and loads every publish under each path, in a stable order.
pub fn load_all(paths: &[PathBuf]) -> Result<Vec<Take>> {
    let mut takes = Vec::new();
    for path in paths {
        let found = find_publishes(path)?;
        if found.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no publish.json found under it",
                path.display()
            )));
        }
        for f in &found {
            takes.push(load(f)?);
        }
    }
    Ok(takes)
}
