//! `reckon fleet`: the fleet's certificate authority, one key and certificate per robot and
//! station, and the access rules made from them (see `reckon_bridge::fleet`).

use anyhow::anyhow;
use reckon_bridge::fleet::{self, Role};
use reckon_bridge::session::{self, Security, SessionOptions};
use std::io::Write;
use std::path::PathBuf;

#[derive(Debug, clap::Subcommand)]
pub enum FleetCommand {
    /// Create a fleet: its certificate authority (ca.pem, ca.key 0600) and an empty member
    /// list (fleet.toml), in a new or empty directory (made 0700).
    ///
    /// Example: reckon fleet init /etc/reckon/fleet --name lab
    Init {
        /// The new fleet directory.
        dir: PathBuf,
        /// The fleet's name (in the CA's common name).
        #[arg(long, default_value = "reckon")]
        name: String,
    },
    /// Issue a key (0600) and a certificate for a new member, signed by the fleet's CA: its
    /// common name is NAME, its role is in the certificate (OU) and in fleet.toml.
    #[command(subcommand)]
    Issue(IssueCommand),
    /// Print what a member's Zenoh session is opened with over Zenoh's defaults: mutual TLS
    /// with its files and the access rules made from fleet.toml (deny by default).
    ///
    /// Example: reckon fleet acl robot1 --fleet /etc/reckon/fleet
    Acl {
        /// The member (a robot id or a station name).
        name: String,
        #[command(flatten)]
        dir: FleetDir,
    },
    /// List the members and their roles.
    ///
    /// Example: reckon fleet list --fleet /etc/reckon/fleet
    List {
        #[command(flatten)]
        dir: FleetDir,
        /// JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, clap::Subcommand)]
pub enum IssueCommand {
    /// A robot: NAME is its robot id.
    ///
    /// Example: reckon fleet issue robot robot1 --fleet /etc/reckon/fleet
    Robot {
        /// The robot id.
        name: String,
        #[command(flatten)]
        dir: FleetDir,
        /// Validity [years].
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..=20))]
        years: i32,
    },
    /// A ground station: operators may command robots, observers only watch.
    ///
    /// Example: reckon fleet issue station ground1 --role operator --fleet /etc/reckon/fleet
    Station {
        /// The station's name.
        name: String,
        /// operator or observer.
        #[arg(long)]
        role: StationRole,
        #[command(flatten)]
        dir: FleetDir,
        /// Validity [years].
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..=20))]
        years: i32,
    },
}

/// A station's role.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum StationRole {
    Operator,
    Observer,
}

#[derive(Debug, clap::Args)]
pub struct FleetDir {
    /// The fleet directory.
    #[arg(long = "fleet", env = "RECKON_FLEET")]
    fleet: PathBuf,
}

pub fn fleet(command: &FleetCommand) -> anyhow::Result<()> {
    match command {
        FleetCommand::Init { dir, name } => {
            fleet::init(dir, name)?;
            eprintln!(
                "reckon: fleet {name:?} created in {} (keep ca.key there; give members ca.pem, fleet.toml and their members/NAME)",
                dir.display()
            );
        }
        FleetCommand::Issue(issue) => {
            let (name, role, dir, years) = match issue {
                IssueCommand::Robot { name, dir, years } => (name, Role::Robot, dir, years),
                IssueCommand::Station {
                    name,
                    role,
                    dir,
                    years,
                } => (
                    name,
                    match role {
                        StationRole::Operator => Role::Operator,
                        StationRole::Observer => Role::Observer,
                    },
                    dir,
                    years,
                ),
            };
            let member = fleet::issue(&dir.fleet, name, role, *years)?;
            eprintln!(
                "reckon: {} {name:?} issued: {}/cert.pem and key.pem (0600); copy fleet.toml to every member again, their access rules come from it",
                role.name(),
                member.display()
            );
        }
        FleetCommand::Acl { name, dir } => {
            let manifest = fleet::read_manifest(&dir.fleet)?;
            let role = manifest
                .member(name)
                .map(|m| m.role)
                .ok_or_else(|| anyhow!("{} has no member {name:?}", dir.fleet.display()))?;
            let identity = fleet::identity(&dir.fleet, Some(name), &[role])?;
            let options = SessionOptions {
                connect: Vec::new(),
                listen: vec!["tls/127.0.0.1:0".into()],
                multicast: false,
                zenoh_config: None,
                security: Security::Fleet(identity),
            };
            let text = serde_json::to_string_pretty(&session::generated(&options))?;
            writeln!(std::io::stdout().lock(), "{text}")?;
        }
        FleetCommand::List { dir, json } => {
            let manifest = fleet::read_manifest(&dir.fleet)?;
            let mut out = std::io::stdout().lock();
            if *json {
                writeln!(out, "{}", serde_json::to_string(&manifest)?)?;
            } else {
                writeln!(out, "fleet {}", manifest.fleet)?;
                writeln!(out, "{:<34} {:<9} KEY HERE", "NAME", "ROLE")?;
                for member in &manifest.members {
                    let key = fleet::member_dir(&dir.fleet, &member.name).join("key.pem");
                    writeln!(
                        out,
                        "{:<34} {:<9} {}",
                        member.name,
                        member.role.name(),
                        if key.exists() { "yes" } else { "no" }
                    )?;
                }
            }
        }
    }
    Ok(())
}
