//! The writers: the `.anim` text, and the MEL snippet that selects its nodes for File > Import.

use std::fmt::Write as _;
use std::path::Path;

use super::tangents::slope_to_angle;
use super::units::degrees_per;
use super::{MayaAnim, MayaCurve, WriteOptions};
use crate::formats::keys::KeyFile;
use crate::formats::write_atomic;
use crate::{Error, Result};

/// The file's text.
pub fn to_string(anim: &MayaAnim) -> Result<String> {
    anim.check()
        .map_err(|reason| Error::Invalid(format!("invalid .anim: {reason}")))?;
    let deg_per_unit = degrees_per(&anim.angular_unit)
        .ok_or_else(|| Error::Invalid(format!("unknown angular unit {:?}", anim.angular_unit)))?;
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(out, "animVersion 1.1;");
    let _ = writeln!(out, "mayaVersion {};", anim.maya_version);
    let _ = writeln!(out, "timeUnit {};", anim.time_unit);
    let _ = writeln!(out, "linearUnit {};", anim.linear_unit);
    let _ = writeln!(out, "angularUnit {};", anim.angular_unit);
    if let Some(t) = anim.start_time {
        let _ = writeln!(out, "startTime {t};");
    }
    if let Some(t) = anim.end_time {
        let _ = writeln!(out, "endTime {t};");
    }
    // animImportExport addresses a curve by (row = node index, child count, attribute index); a
    // node's curves are written together, as Maya's own export does.
    for (row, (node, curves)) in rows(anim).into_iter().enumerate() {
        for (index, curve) in curves.into_iter().enumerate() {
            write_curve(&mut out, node, row, index, curve, deg_per_unit);
        }
    }
    Ok(out)
}

/// The file's nodes in row order (first appearance), each with its curves in order: File >
/// Import pastes row N onto the N-th selected node.
pub fn rows(anim: &MayaAnim) -> Vec<(&str, Vec<&MayaCurve>)> {
    let mut rows: Vec<(&str, Vec<&MayaCurve>)> = Vec::new();
    for curve in &anim.curves {
        match rows.iter_mut().find(|(n, _)| *n == curve.node) {
            Some((_, curves)) => curves.push(curve),
            None => rows.push((&curve.node, vec![curve])),
        }
    }
    rows
}

fn write_curve(
    out: &mut String,
    node: &str,
    row: usize,
    index: usize,
    curve: &MayaCurve,
    deg_per_unit: f64,
) {
    let _ = writeln!(
        out,
        "anim {} {} {node} {row} 0 {index};",
        curve.attribute, curve.leaf
    );
    let _ = writeln!(out, "animData {{");
    let _ = writeln!(out, "  input time;");
    let _ = writeln!(out, "  output {};", curve.output.word());
    let _ = writeln!(out, "  weighted 0;");
    let _ = writeln!(out, "  preInfinity constant;");
    let _ = writeln!(out, "  postInfinity constant;");
    let _ = writeln!(out, "  keys {{");
    for k in &curve.keys {
        let angle = |slope: f64| slope_to_angle(slope, deg_per_unit);
        let locked = u8::from(k.in_slope == k.out_slope);
        let _ = writeln!(
            out,
            "    {} {} fixed fixed {locked} 0 0 {} 1 {} 1;",
            k.frame,
            k.value,
            angle(k.in_slope),
            angle(k.out_slope)
        );
    }
    let _ = writeln!(out, "  }}");
    let _ = writeln!(out, "}}");
}

/// A MEL snippet for the TD: selects the `.anim`'s nodes in its row order (in the character's
/// namespace, set at its top), so that File > Import (animImport) pastes each row onto its own
/// node. Stops, selecting nothing, when a node is missing: the rows after it would land on the
/// wrong nodes.
pub fn selection_mel(anim: &MayaAnim, anim_file: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "// audio2rig: select the nodes of {anim_file} in its row order, then File > Import it\n\
         // (animImport pastes row N onto the N-th selected node).\n\
         // Set $ns to the character's namespace (\"\" for none).\n\
         string $ns = \"\";"
    );
    let nodes: Vec<String> = rows(anim).iter().map(|(n, _)| format!("\"{n}\"")).collect();
    let _ = writeln!(out, "string $audio2rigNodes[] = {{{}}};", nodes.join(", "));
    let _ = writeln!(
        out,
        "string $audio2rigSelect[];\n\
         for ($n in $audio2rigNodes) {{\n\
         \x20   string $name = ($ns == \"\") ? $n : ($ns + \":\" + $n);\n\
         \x20   if (!`objExists $name`) {{\n\
         \x20       error (\"audio2rig: no node \" + $name + \" in the scene; nothing selected\");\n\
         \x20   }}\n\
         \x20   $audio2rigSelect[size($audio2rigSelect)] = $name;\n\
         }}\n\
         select -replace $audio2rigSelect;\n\
         // Then: file -import -type \"animImport\" \"{anim_file}\";"
    );
    out
}

/// The selection snippet beside an `.anim` (`<name>.mel` beside `<name>.anim`).
pub fn write_selection_mel(path: &Path, anim: &MayaAnim, anim_file: &str) -> Result<()> {
    write_atomic(path, selection_mel(anim, anim_file).as_bytes())
}

pub fn write(path: &Path, anim: &MayaAnim) -> Result<()> {
    let text =
        to_string(anim).map_err(|e| Error::format(path, format!("refusing to write: {e}")))?;
    write_atomic(path, text.as_bytes())
}

/// The `.anim` export of a key file, beside its `.keys.json`.
/// Writes `anim` to `path` and, beside it, `<stem>.mel` that selects its nodes in its row order
/// (for File > Import); returns the `.mel`'s path.
pub fn write_with_selection_mel(path: &Path, anim: &MayaAnim) -> Result<std::path::PathBuf> {
    write(path, anim)?;
    let mel = path.with_extension("mel");
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    write_selection_mel(&mel, anim, &name)?;
    Ok(mel)
}

pub fn write_keys(path: &Path, keys: &KeyFile) -> Result<()> {
    let anim = MayaAnim::from_key_file(keys, &WriteOptions::default())
        .map_err(|e| Error::format(path, format!("refusing to write: {e}")))?;
    write(path, &anim)
}
