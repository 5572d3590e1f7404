//! `vlaguard demo`: until the mesh lands, a real smoke of each native layer.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::{ensure, LabError, Result};
use serde::Serialize;
use vlaguard_protocol::{codec, keys, net, Envelope, Heartbeat, Limits, NodeId, Payload, Role, Topic};

/// Zenoh loopback round trips measured by the demo.
#[derive(Debug, Serialize)]
struct ZenohSmoke {
    round_trips: usize,
    p50_ms: f64,
    max_ms: f64,
}

#[derive(Debug, Serialize)]
struct DemoReport {
    mujoco: vlaguard_sim_world::smoke::RenderSmoke,
    png: String,
    torch: vlaguard_agent::smoke::TorchSmoke,
    zenoh: ZenohSmoke,
}

/// One check of each native layer: a MuJoCo render written to `out`, libtorch
/// training steps, Zenoh round trips on loopback; prints each and writes `json`.
pub fn run(out: &Path, json: Option<&Path>) -> Result<()> {
    std::fs::create_dir_all(out).map_err(LabError::io(format!("creating {}", out.display())))?;
    let png = out.join("smoke_overhead.png");
    let mujoco = vlaguard_sim_world::smoke::render_smoke(&png, 1000, 128)?;
    println!(
        "mujoco : {} steps at {:.0} steps/s; cube fell {:.3} m -> {:.3} m; {}x{} render {:.1} ms; cube covers {:.1}% of {}",
        mujoco.steps,
        mujoco.steps_per_second,
        mujoco.cube_height.0,
        mujoco.cube_height.1,
        mujoco.image_size,
        mujoco.image_size,
        mujoco.render_ms,
        mujoco.red_fraction * 100.0,
        png.display()
    );
    let torch = vlaguard_agent::smoke::torch_smoke(50, 0)?;
    println!(
        "tch    : {} params, {} AdamW steps, loss {:.4} -> {:.4}, {:.1} ms/step, input gradient: {}",
        torch.parameters, torch.steps, torch.initial_loss, torch.final_loss, torch.step_ms, torch.input_gradient
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(LabError::io("starting the tokio runtime"))?;
    let zenoh = runtime.block_on(zenoh_round_trips(50))?;
    println!(
        "zenoh  : {} round trips between two loopback sessions, p50 {:.2} ms, max {:.2} ms",
        zenoh.round_trips, zenoh.p50_ms, zenoh.max_ms
    );
    let report = DemoReport { mujoco, png: png.display().to_string(), torch, zenoh };
    Ok(vlaguard_node::write_json(json, &report)?)
}

/// Session A sends a heartbeat to B, B echoes it back; A times each trip.
async fn zenoh_round_trips(n: usize) -> Result<ZenohSmoke> {
    const FLEET: &str = "demo";
    let sessions = net::open_loopback_mesh(2).await?;
    let (a, b) = (&sessions[0], &sessions[1]);
    let ping = keys::key(FLEET, Topic::Health(Role::Operator), "ping")?;
    let pong = keys::key(FLEET, Topic::Health(Role::Operator), "pong")?;
    let b_in = b.declare_subscriber(ping.as_str()).await.map_err(|e| LabError::failed("zenoh", e))?;
    let a_in = a.declare_subscriber(pong.as_str()).await.map_err(|e| LabError::failed("zenoh", e))?;
    // Each side announces itself after subscribing; once each sees the
    // other's token, its puts are routed.
    let mut tokens = Vec::new();
    for (session, id) in [(a, "ping"), (b, "pong")] {
        let own = keys::alive(FLEET, Role::Operator, id)?;
        tokens.push(session.liveliness().declare_token(own.as_str()).await.map_err(|e| LabError::failed("zenoh", e))?);
    }
    for (session, peer) in [(a, "pong"), (b, "ping")] {
        let theirs = keys::alive(FLEET, Role::Operator, peer)?;
        net::wait_for_tokens(session, theirs.as_str(), 1, Duration::from_secs(10)).await?;
    }

    let mut times = Vec::with_capacity(n);
    for seq in 0..n as u64 {
        let env = Envelope::new(
            FLEET,
            NodeId { role: Role::Operator, id: "ping".into() },
            seq,
            vlaguard_protocol::envelope::now_ns(),
            Payload::Heartbeat(Heartbeat { uptime_ns: 0, last_tick: seq, dropped_messages: 0 }),
        );
        let start = Instant::now();
        a.put(ping.as_str(), codec::encode(&env)?).await.map_err(|e| LabError::failed("zenoh", e))?;
        let got = tokio::time::timeout(Duration::from_secs(5), b_in.recv_async())
            .await
            .map_err(|e| LabError::failed("waiting for the echo", e))?
            .map_err(|e| LabError::failed("zenoh", e))?;
        let (_, echoed) = codec::decode_on_key(got.key_expr().as_str(), &got.payload().to_bytes(), &Limits::default())?;
        let reply = Envelope { sender: NodeId { role: Role::Operator, id: "pong".into() }, ..echoed };
        b.put(pong.as_str(), codec::encode(&reply)?).await.map_err(|e| LabError::failed("zenoh", e))?;
        let back = tokio::time::timeout(Duration::from_secs(5), a_in.recv_async())
            .await
            .map_err(|e| LabError::failed("waiting for the echo", e))?
            .map_err(|e| LabError::failed("zenoh", e))?;
        let (_, back) = codec::decode_on_key(back.key_expr().as_str(), &back.payload().to_bytes(), &Limits::default())?;
        ensure!(back.seq == seq, "round trip {seq} came back as {}", back.seq);
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    drop((tokens, a_in, b_in));
    net::close_all(sessions).await?;
    times.sort_by(f64::total_cmp);
    Ok(ZenohSmoke { round_trips: n, p50_ms: times[n / 2], max_ms: times[n - 1] })
}
