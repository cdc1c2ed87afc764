//! `reckon-bridge`: forwards the robot's topics from shared memory to Zenoh
//! (`reckon/<robot>/<topic>`, the sample bytes with the layout fingerprint attached), each
//! within its rate limit, and publishes remote setpoints from `reckon/<robot>/control/setpoint`
//! into shared memory with a deadline on the robot's clock. While it runs it holds the
//! liveliness token `reckon/<robot>/@alive` and answers `reckon/<robot>/@info` (JSON).
//!
//! It never holds the robot back: subscribers use safe overflow (a slow bridge loses its own
//! oldest samples, the publishers never wait), Zenoh drops messages under congestion instead
//! of blocking, and the bridge is a process of its own.

use anyhow::anyhow;
use clap::Parser;
use reckon_bridge::config::{self, Route};
use reckon_bridge::inbound::{Gate, Policy, relay};
use reckon_bridge::keys;
use reckon_bridge::outbound::{Outbound, bridge_info};
use reckon_bridge::session::{self, ZenohArgs};
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use zenoh::Wait;

/// The Zenoh bridge of one robot: its topics out to the network, setpoints in.
///
/// Example: reckon-bridge --robot-id robot1 --config /etc/reckon/robot.toml   ([bridge] table)
#[derive(Debug, Parser)]
#[command(name = "reckon-bridge", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The daemon's configuration, whose [bridge] table says what to forward (defaults
    /// without it: the pose at 10 Hz, sensors and compass at 2 Hz, the daemon's status and
    /// events; setpoints in).
    #[arg(long)]
    config: Option<PathBuf>,
    /// This robot's id, the second chunk of its keys: reckon/<robot-id>/<topic>.
    #[arg(long, env = "RECKON_ROBOT_ID")]
    robot_id: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    keys::validate_robot_id(&args.robot_id).map_err(|e| anyhow!("--robot-id: {e}"))?;
    let robot = args.robot_id.as_str();
    let settings = config::load(args.config.as_deref())?;
    let prefix = args.common.prefix()?;
    let options = args
        .zenoh
        .over(&settings.config, session::Who::Robot(robot))?;
    let session = session::open(&options)?;
    let policy = match &options.security {
        session::Security::Fleet(identity) => Policy::Fleet(identity.manifest.clone()),
        session::Security::Insecure => {
            tracing::warn!(
                "insecure: plain TCP on loopback, no certificates; anyone on this machine may command"
            );
            Policy::Insecure
        }
    };
    let node = IpcNode::new(&prefix, "bridge")?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "bridge")?;

    let mut outbound = Outbound::open(&node, &session, robot, &settings.out)?;
    let out_stats = outbound.stats();

    let gates: Vec<(Route, Arc<Mutex<Gate>>)> = settings
        .inbound
        .iter()
        .map(|route| {
            let gate = Gate::new(robot, route.topic, route.max_rate_hz, policy.clone());
            (*route, Arc::new(Mutex::new(gate)))
        })
        .collect();
    let validity_ns = reckon_ipc_types::time::ms_to_ns(settings.config.command_validity_ms);
    for (route, gate) in &gates {
        relay::start(&prefix, &session, *route, validity_ns, Arc::clone(gate))?;
    }

    let info = {
        let robot = robot.to_string();
        let command_validity_ms = settings.config.command_validity_ms;
        let options = options.clone();
        move || bridge_info(&robot, command_validity_ms, &options, &out_stats, &gates)
    };
    let info_key = keys::info_key(robot);
    let _queryable = session
        .declare_queryable(info_key.clone())
        .callback(move |query| {
            let reply = info().json().to_string();
            if let Err(error) = query.reply(info_key.clone(), reply).wait() {
                tracing::debug!("answering an info query: {error}");
            }
        })
        .wait()
        .map_err(|e| anyhow!("declaring the info queryable: {e}"))?;
    let token = session
        .liveliness()
        .declare_token(keys::alive_key(robot))
        .wait()
        .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;
    tracing::info!(
        robot,
        zenoh_id = %session.zid(),
        out = settings.out.len(),
        identity = options.identity_name(),
        "bridge running: connect {:?}, listen {:?}, multicast {}",
        options.connect,
        options.listen,
        options.multicast
    );

    outbound.run(&mut heartbeat)?;
    // Leave at once, so ground stations see it now rather than at a timeout.
    drop(token);
    let _ = session.close().wait();
    Ok(())
}
