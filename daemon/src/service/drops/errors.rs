//! The error files beside a drop (`<name>.error.json`): what went wrong and what the animator can
//! do about it, written inside the roots.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use audio2rig_core::character::Character;

use audio2rig_core::formats::error;
use tracing::warn;

use super::{LOG, drop_name, file_name};
use crate::service::confine::Dir;
use crate::service::state::Handle;
use crate::show::character;
use crate::show::layout::{self, error_path};

/// The error file's message and help for a drop without a character.
pub(super) fn unresolved_report(
    characters: &BTreeMap<String, Character>,
    seq: &str,
    shot: &str,
    why: character::Unresolved,
) -> (String, String) {
    // The names a sidecar can give: a cast's members, not the cast's own name.
    let configured = character::speakers(characters).join(", ");
    match why {
        character::Unresolved::NamedUnconfigured(c) => {
            match characters.get(&c).and_then(|k| k.cast.as_ref()) {
                Some(cast) => (
                    format!("the sidecar names the cast {c:?}, not the member of it who speaks"),
                    format!(
                        "Name the member who speaks ({}) in the sidecar's \"character\": the cast's \
                     model keys each member in its own style.",
                        cast.members.join(", ")
                    ),
                ),
                None => unconfigured(&c, &configured),
            }
        }
        character::Unresolved::PublishedUnconfigured { character: one, .. } => (
            format!(
                "shot {seq}/{shot} has published animation of {one} only, and the daemon has no \
                 config for {one}"
            ),
            format!(
                "Name a configured character ({configured}) in a sidecar <name>.json beside the \
                 WAV, or ask for {one} to be added to the daemon's config."
            ),
        ),
        character::Unresolved::Nothing { .. } => (
            format!(
                "no character to key for: shot {seq}/{shot} has no published character, the \
                 sidecar names none and no default_character is configured"
            ),
            format!(
                "Add a sidecar <name>.json beside the WAV: {{\"format\": \"audio2rig-settings\", \
                 \"version\": 1, \"character\": \"...\"}} with one of: {configured}."
            ),
        ),
        character::Unresolved::Ambiguous { characters, .. } => (
            format!(
                "ambiguous: shot {seq}/{shot} has published animation of {}, so the daemon will \
                 not guess which one speaks",
                characters.join(" and ")
            ),
            format!(
                "Add a sidecar <name>.json beside the WAV naming the character: {{\"format\": \
                 \"audio2rig-settings\", \"version\": 1, \"character\": \"{}\"}}.",
                characters[0]
            ),
        ),
    }
}

/// The message and help for a sidecar naming a character no config serves.
fn unconfigured(c: &str, configured: &str) -> (String, String) {
    (
        format!("the sidecar names the character {c:?}, which the daemon has no config for"),
        format!(
            "Use one of the configured characters ({configured}) in the sidecar's \"character\", \
             or ask for {c:?} to be added to the daemon's config."
        ),
    )
}

/// `<name>.error.json`: the format is the core's ([`audio2rig_core::formats::error`]).
pub use audio2rig_core::formats::error::{ErrorReport, Retry};

/// The error file of a drop waiting for its character's first model: automatic, unless that
/// character's training keeps failing, which it then says (with when it is tried again).
pub(super) fn waiting_report(h: &Handle, wav: &Path, character: &str) -> ErrorReport {
    let failure = h.training_failure(character);
    let (message, help) = match failure {
        None => (
            format!("no model for {character} is trained yet, so this WAV cannot be keyed now"),
            "Nothing to do: it is keyed automatically as soon as the first model of this \
             character is active (after its shots are published)."
                .to_string(),
        ),
        Some(why) => (
            format!(
                "no model for {character} yet: its training failed ({why}), so this WAV cannot \
                 be keyed now"
            ),
            "Nothing to do here: the training is tried again at the next publish of this \
             character, at the next start of the daemon and every night; this WAV is keyed as \
             soon as a model is active. If it keeps failing, `audio2rig status` says why."
                .to_string(),
        ),
    };
    ErrorReport {
        message,
        help,
        retry: Retry::Automatic,
        wav: file_name(wav),
        character: Some(character.to_string()),
    }
}

/// Rewrites the error files of the drops waiting for `character`'s model (its training failed,
/// or failed no more).
pub async fn refresh_waiting(h: &Handle, character: &str) {
    for (wav, c) in h.waiting_drops() {
        if c != character {
            continue;
        }
        let Some((root, addr)) = h
            .layouts
            .iter()
            .enumerate()
            .find_map(|(i, l)| l.parse_drop_dir(&wav).map(|a| (i, a)))
        else {
            continue;
        };
        let dir = h.layouts[root].result_dir(&addr.seq, &addr.shot);
        write_error(
            h,
            &dir,
            &drop_name(&wav),
            &waiting_report(h, &wav, character),
        )
        .await;
    }
}

/// Whether a drop's result files are all there: the key file, and the `.anim` when asked for.
pub fn results_present(roots: &[PathBuf], result_dir: &Path, name: &str, maya: bool) -> bool {
    let Ok(dir) = Dir::open(roots, result_dir, false) else {
        return false;
    };
    layout::results_complete(name, maya, |file| dir.exists(file))
}

pub(crate) fn file_names(name: &str) -> (String, String, String) {
    (
        layout::keys_file(name),
        layout::maya_anim_file(name),
        layout::error_file(name),
    )
}

/// `<name>.error.json` (format `audio2rig-error`, version 1), written inside the roots; where
/// it cannot be (the out/ folder leads outside them, a full disk) the failure is logged and kept
/// for `status`.
pub async fn write_error(h: &Handle, result_dir: &Path, name: &str, report: &ErrorReport) {
    let at = crate::service::state::now_rfc3339();
    let bytes = match error::to_vec(report, &at) {
        Ok(b) => b,
        Err(e) => {
            warn!(target: LOG, "cannot encode an error file: {e}");
            return;
        }
    };
    let roots = h.config.roots.clone();
    let dir = result_dir.to_path_buf();
    let error_name = layout::error_file(name);
    let path = error_path(result_dir, name);
    let written = tokio::task::spawn_blocking(move || {
        let dir = Dir::open(&roots, &dir, true).map_err(|e| e.to_string())?;
        dir.write_unit(&[(&error_name, &bytes)], &[])
            .map_err(|e| format!("{}: {e}", path.display()))
    })
    .await
    .unwrap_or_else(|e| Err(e.to_string()));
    if let Err(e) = written {
        h.record_error(
            "drop",
            Some(result_dir),
            format!("cannot write the error file of {name}: {e}"),
        );
    }
}

#[cfg(test)]
mod tests {
    use audio2rig_core::character::Cast;

    use super::*;

    #[test]
    fn a_sidecar_naming_a_cast_is_told_to_name_the_member() {
        let mut duo = Character::new("duo", 24.0);
        duo.cast = Some(Cast::of_characters(vec!["ann".into(), "bob".into()]));
        let characters = BTreeMap::from([
            ("duo".to_string(), duo),
            ("sam".to_string(), Character::new("sam", 24.0)),
        ]);
        let report = |name: &str| {
            let why = character::Unresolved::NamedUnconfigured(name.into());
            unresolved_report(&characters, "sq010", "sh010", why)
        };
        let (message, help) = report("duo");
        assert!(message.contains("the cast \"duo\""), "{message}");
        assert!(help.contains("(ann, bob)"), "{help}");
        let (message, help) = report("carl");
        assert!(message.contains("no config for"), "{message}");
        assert!(help.contains("ann, bob, sam"), "{help}");
    }
}
