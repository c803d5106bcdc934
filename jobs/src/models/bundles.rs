//! Where bundles are kept, and their bytes checked against their sha256.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use sqlx::AnyConnection;

use super::{ModelBundle, ModelInfo, ModelStore};
use crate::error::{Error, Result};

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Where the bundles' bytes are kept.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum BundleStore {
    /// In the database's `model_bundles` table.
    #[default]
    Database,
    /// In a content-addressed folder (shared storage every host mounts; the path as this host
    /// sees it).
    Folder(PathBuf),
}

impl BundleStore {
    /// A bundle's file in the folder: `<folder>/<sha256[..2]>/<sha256>.a2r`.
    pub fn file(folder: &Path, sha256: &str) -> PathBuf {
        folder
            .join(sha256.get(..2).unwrap_or("00"))
            .join(format!("{sha256}.a2r"))
    }
}

impl ModelStore {
    /// A bundle's bytes (from the database, else the folder), checked against its sha256.
    pub(super) async fn load_verified(
        &self,
        conn: &mut AnyConnection,
        id: i64,
        info: ModelInfo,
    ) -> Result<ModelBundle> {
        let pruned = || Error::BundlePruned {
            character: info.character.clone(),
            version: info.version,
        };
        // SQLite would hand back a damaged value stored as text as TEXT: read it as bytes, so
        // that it fails its checksum instead of failing to decode.
        let bytes: Option<Vec<u8>> = sqlx::query_scalar(self.db.pick(&[
            "SELECT CAST(bundle AS BLOB) FROM model_bundles WHERE model_id = $1",
            "SELECT bundle FROM model_bundles WHERE model_id = $1",
        ]))
        .bind(id)
        .fetch_optional(&mut *conn)
        .await?;
        let bytes = match (bytes, &self.bundles) {
            (Some(b), _) => b,
            (None, _) if info.pruned_at.is_some() => return Err(pruned()),
            (None, BundleStore::Folder(folder)) => {
                let file = BundleStore::file(folder, &info.sha256);
                std::fs::read(&file).map_err(|source| Error::BundleFile {
                    character: info.character.clone(),
                    version: info.version,
                    path: file,
                    source,
                })?
            }
            (None, BundleStore::Database) => {
                return Err(Error::BundleElsewhere {
                    character: info.character.clone(),
                    version: info.version,
                });
            }
        };
        let actual = sha256_hex(&bytes);
        if actual != info.sha256 {
            return Err(Error::CorruptModel {
                character: info.character,
                version: info.version,
                expected: info.sha256,
                actual,
            });
        }
        Ok(ModelBundle { info, bytes })
    }
}

/// Writes a bundle into the folder under its sha256: a temp file beside, synced, renamed (the
/// same content twice is one file).
pub(super) fn write_bundle_file(folder: &Path, sha256: &str, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let file = BundleStore::file(folder, sha256);
    let io = |source| Error::BundleFile {
        character: String::new(),
        version: 0,
        path: file.clone(),
        source,
    };
    if file.is_file() && std::fs::read(&file).is_ok_and(|b| sha256_hex(&b) == sha256) {
        return Ok(());
    }
    let dir = file.parent().unwrap_or(folder);
    std::fs::create_dir_all(dir).map_err(io)?;
    let tmp = dir.join(format!(".{sha256}.{}.tmp", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(io)?;
    std::fs::rename(&tmp, &file).map_err(io)?;
    Ok(())
}
