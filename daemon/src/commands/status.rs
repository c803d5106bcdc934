//! `audio2rig status`: the running daemon's report (`GET /status`), or the database's when no
//! daemon answers.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use audio2rig_jobs::{Db, DbOptions, Hosts, ModelStore, Queue, Shots};

use crate::service::config::Config;
use crate::service::{client, status};

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// The daemon's config (TOML): where its API and database are.
    #[arg(long)]
    pub config: PathBuf,
    /// Print the report as JSON (what GET /status answers).
    #[arg(long)]
    pub json: bool,
}

/// `audio2rig status`: asks the running daemon; when none answers, reads the database.
pub fn run(args: StatusArgs) -> anyhow::Result<()> {
    let (config, json) = (&Config::load(&args.config)?, args.json);
    let address = std::fs::read_to_string(config.api_address_file())
        .ok()
        .and_then(|s| s.trim().parse::<SocketAddr>().ok())
        .unwrap_or(config.api.address);
    let report = match client::get(
        address,
        "/status",
        config.api.token.as_deref(),
        Duration::from_secs(3),
    ) {
        Ok((200, body)) => serde_json::from_str::<status::StatusReport>(&body)?,
        _ => {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let db = Db::open_with(
                    config.database.clone(),
                    DbOptions {
                        create_if_missing: false,
                        ..DbOptions::default()
                    },
                )
                .await?;
                let queue = Queue::new(db.clone(), Default::default());
                let models = ModelStore::new(db.clone(), Default::default());
                let shots = Shots::new(db.clone());
                let hosts = Hosts::new(db.clone());
                let r =
                    status::build(&queue, &models, &shots, &hosts, &config.characters, None).await;
                db.close().await;
                anyhow::Ok(r?)
            })?
        }
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", status::render(&report));
    }
    Ok(())
}
