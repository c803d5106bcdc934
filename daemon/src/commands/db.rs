//! `audio2rig db recover`: copies what can be read of a damaged database into a new one (the
//! daemon refuses to start on a database that fails SQLite's quick_check).

use std::path::PathBuf;

use super::shared::{DbArgs, block_on};

#[derive(Debug, clap::Args)]
pub struct DbCommandArgs {
    #[command(flatten)]
    db: DbArgs,
    #[command(subcommand)]
    command: DbCommand,
}

#[derive(Debug, clap::Subcommand)]
enum DbCommand {
    /// Copy every readable row of the database into a new file (stop the daemon first).
    Recover {
        /// The new database to write (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(args: DbCommandArgs) -> anyhow::Result<()> {
    match args.command {
        DbCommand::Recover { out } => {
            let from = args.db.path();
            if !from.exists() {
                anyhow::bail!("no database at {}", from.display());
            }
            // A running daemon must not write while its file is copied.
            let _lock = audio2rig_jobs::DbLock::acquire(&from)?;
            let recovered = block_on(audio2rig_jobs::recover(&from, &out))??;
            for (table, copied, lost) in &recovered.tables {
                println!("{table:<14} {copied:>8} rows kept, {lost} unreadable");
            }
            println!(
                "recovered into {}; point the daemon's `database` at it",
                out.display()
            );
        }
    }
    Ok(())
}
