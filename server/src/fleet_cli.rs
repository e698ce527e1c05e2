//! `af-server fleet ...`: the fleet's certificates for the link's mutual TLS.

use std::path::PathBuf;

use af_common::config::FleetConfig;
use af_common::dataset::FLEET_FILE;
use af_server::certs::{CertOptions, Validity, make_fleet_certs};
use anyhow::Context;
use clap::{Args, Subcommand};

#[derive(Subcommand)]
pub enum FleetCommand {
    /// Make the fleet CA, the server's certificate and one per robot of the roster (only what is
    /// missing: an existing CA and certificates are kept).
    Certs(CertsArgs),
}

#[derive(Args)]
pub struct CertsArgs {
    /// The roster: a fleet file (fleet.toml) or its folder.
    #[arg(long)]
    fleet_file: PathBuf,
    /// Folder for the certificates and keys (created owner-only).
    #[arg(long)]
    out: PathBuf,
    /// Another name the agents reach the server by, a DNS name or an IP address (repeatable), besides
    /// localhost, 127.0.0.1 and ::1; e.g. `server` for the compose fleet.
    #[arg(long)]
    san: Vec<String>,
    /// Validity of the server's and the robots' new certificates, days.
    #[arg(long, default_value_t = 825)]
    days: u32,
}

pub fn run(command: FleetCommand) -> anyhow::Result<()> {
    match command {
        FleetCommand::Certs(args) => certs(&args),
    }
}

fn certs(args: &CertsArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.days > 0, "--days must be positive");
    let file = if args.fleet_file.is_dir() { args.fleet_file.join(FLEET_FILE) } else { args.fleet_file.clone() };
    let fleet: FleetConfig = af_common::config::load(&file)?;
    let options = CertOptions { server_names: args.san.clone(), leaf: Validity::days(args.days), ..Default::default() };
    let report = make_fleet_certs(&fleet, &args.out, &options)
        .with_context(|| format!("making the certificates of fleet {} in {}", fleet.name, args.out.display()))?;
    af_common::outln!(
        "fleet {}: CA {} in {}; {} certificates issued, {} kept",
        fleet.name,
        if report.ca_created { "created" } else { "reused" },
        args.out.display(),
        report.issued.len(),
        report.kept.len()
    );
    for p in &report.issued {
        af_common::outln!("  issued {}", p.display());
    }
    Ok(())
}
