//! The fleet over real UDP on loopback: addressing as PX4 and ArduPilot do
//! it, hostile datagrams, and run-time faults. Every socket binds port 0 or
//! a port just found free; every wait is for a condition, bounded.
#![allow(clippy::unwrap_used)]

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use formationd_sitl::codec;
use formationd_sitl::fleet::{Fleet, FleetConfig, FleetHandle};
use formationd_sitl::vehicle::Personality;
use formationd_sitl::{MavMessage, SitlError};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavResult, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA,
};
use mavlink::MavHeader;
use tokio::net::UdpSocket;
use tokio::time::{timeout, Instant};

const LOCALHOST: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
/// Upper bound of any wait for something that should happen within ~1 s.
const PATIENCE: Duration = Duration::from_secs(10);

fn gcs_header() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

fn frame(msg: &MavMessage) -> Vec<u8> {
    let mut b = Vec::new();
    codec::encode_v2(&mut b, gcs_header(), msg);
    b
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    })
}

fn arm(target: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: target,
        target_component: 1,
        ..Default::default()
    })
}

/// Receive until `pred` matches a decoded message, or PATIENCE runs out.
async fn recv_until(
    sock: &UdpSocket,
    mut pred: impl FnMut(&MavHeader, &MavMessage) -> bool,
) -> Option<(MavHeader, MavMessage, SocketAddr)> {
    let deadline = Instant::now() + PATIENCE;
    let mut buf = vec![0u8; 2048];
    loop {
        let left = deadline.checked_duration_since(Instant::now())?;
        let (n, from) = match timeout(left, sock.recv_from(&mut buf)).await {
            Ok(Ok(x)) => x,
            Ok(Err(_)) => continue,
            Err(_) => return None,
        };
        let mut found = None;
        codec::decode_datagram(&buf[..n], |h, m| {
            if found.is_none() && pred(&h, &m) {
                found = Some((h, m));
            }
        });
        if let Some((h, m)) = found {
            return Some((h, m, from));
        }
    }
}

async fn wait_for_stats(
    h: &FleetHandle,
    id: u8,
    mut pred: impl FnMut(&formationd_sitl::VehicleStats) -> bool,
) -> formationd_sitl::VehicleStats {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let s = h.vehicle_stats(id).await.unwrap();
        if pred(&s) {
            return s;
        }
        assert!(Instant::now() < deadline, "condition never met: {s:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Two consecutive free UDP ports on loopback, held bound.
async fn consecutive_pair() -> (UdpSocket, UdpSocket) {
    for _ in 0..200 {
        let a = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
        let p = a.local_addr().unwrap().port();
        if p == u16::MAX {
            continue;
        }
        if let Ok(b) = UdpSocket::bind((LOCALHOST, p + 1)).await {
            return (a, b);
        }
    }
    panic!("no two consecutive free UDP ports on loopback");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_sends_to_its_fixed_remote_without_being_contacted() {
    let (c0, c1) = consecutive_pair().await;
    let cfg = FleetConfig {
        vehicles: 2,
        personality: Personality::Px4,
        listen_base: 0,
        send_base: c0.local_addr().unwrap().port(),
        bind: LOCALHOST,
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    for (sock, id) in [(&c0, 1u32), (&c1, 2)] {
        let (hdr, m, from) = recv_until(sock, |_, m| matches!(m, MavMessage::HEARTBEAT(_)))
            .await
            .expect("heartbeat");
        assert_eq!(hdr.system_id, id);
        assert_eq!(hdr.component_id, 1);
        assert_eq!(
            from,
            h.local_addrs()[id as usize - 1],
            "sent from the vehicle's own port"
        );
        let MavMessage::HEARTBEAT(hb) = m else {
            unreachable!()
        };
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    }
    // Commands sent from elsewhere are answered at the fixed remote.
    let other = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    other
        .send_to(&frame(&arm(1)), h.local_addrs()[0])
        .await
        .unwrap();
    let ack = recv_until(&c0, |_, m| matches!(m, MavMessage::COMMAND_ACK(_)))
        .await
        .expect("ack at fixed remote");
    let MavMessage::COMMAND_ACK(a) = ack.1 else {
        unreachable!()
    };
    assert_eq!(
        (a.command, a.result),
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED
        )
    );
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_answers_its_last_sender_and_nobody_before_contact() {
    let cfg = FleetConfig {
        vehicles: 1,
        personality: Personality::ArduPilot,
        listen_base: 0,
        send_base: 1,
        bind: LOCALHOST,
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    let vehicle = h.local_addrs()[0];
    // Before contact it has things to say but nobody to say them to.
    let s = wait_for_stats(&h, 1, |s| s.no_remote >= 2).await;
    assert_eq!(s.datagrams_out, 0, "nothing sent before first contact");

    let a = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    a.send_to(&frame(&gcs_heartbeat()), vehicle).await.unwrap();
    let (hdr, m, _) = recv_until(&a, |_, m| matches!(m, MavMessage::HEARTBEAT(_)))
        .await
        .expect("reply to a");
    assert_eq!(hdr.system_id, 1);
    let MavMessage::HEARTBEAT(hb) = m else {
        unreachable!()
    };
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);

    // A second client takes over: replies now go to b.
    let b = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    b.send_to(&frame(&arm(1)), vehicle).await.unwrap();
    let ack = recv_until(&b, |_, m| matches!(m, MavMessage::COMMAND_ACK(_))).await;
    assert!(ack.is_some(), "the last sender gets the ACK");
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_datagrams_are_counted_and_dropped() {
    let cfg = FleetConfig {
        vehicles: 1,
        personality: Personality::ArduPilot,
        listen_base: 0,
        send_base: 1,
        bind: LOCALHOST,
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    let vehicle = h.local_addrs()[0];
    let c = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    let good = frame(&arm(1));
    // Garbage, truncations, a bad CRC, a valid frame after junk.
    let mut bad_crc = good.clone();
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 0x5a;
    let mut junk_then_good = vec![0x00, 0x13, 0xfd, 0x02, 0x55];
    junk_then_good.extend_from_slice(&frame(&gcs_heartbeat()));
    let mut seed = 0x1234_5678_u64;
    let mut datagrams: Vec<Vec<u8>> = vec![
        vec![],
        vec![0xfd],
        vec![0xfe, 0xff],
        good[..good.len() - 1].to_vec(),
        bad_crc,
    ];
    for _ in 0..50 {
        let len = (seed % 300) as usize;
        let mut d = Vec::with_capacity(len);
        for _ in 0..len {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            d.push((seed >> 56) as u8);
        }
        datagrams.push(d);
    }
    for d in &datagrams {
        c.send_to(d, vehicle).await.unwrap();
    }
    c.send_to(&junk_then_good, vehicle).await.unwrap();
    let s = wait_for_stats(&h, 1, |s| s.datagrams_in > datagrams.len() as u64).await;
    assert!(s.decode.rejected() >= 3, "{s:?}");
    assert!(s.decode.bad_crc >= 1 && s.decode.truncated >= 2, "{s:?}");
    assert!(
        s.decode.frames_ok >= 1,
        "the frame behind the junk decoded: {s:?}"
    );
    let snap = h.snapshot(1).await.unwrap();
    assert!(
        !snap.armed,
        "the truncated and corrupted ARM frames did nothing"
    );
    assert_eq!(snap.local_position, [0.0; 3]);
    // Still alive and answering.
    c.send_to(&good, vehicle).await.unwrap();
    let ack = recv_until(&c, |_, m| matches!(m, MavMessage::COMMAND_ACK(_))).await;
    assert!(ack.is_some());
    assert!(h.snapshot(1).await.unwrap().armed);
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runtime_faults_kill_reboot_and_loss() {
    let client = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    let cfg = FleetConfig {
        vehicles: 1,
        personality: Personality::Px4,
        listen_base: 0,
        send_base: client.local_addr().unwrap().port(),
        bind: LOCALHOST,
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    assert!(
        recv_until(&client, |_, m| matches!(m, MavMessage::HEARTBEAT(_)))
            .await
            .is_some()
    );

    // 100 % outgoing loss: the vehicle talks, nothing arrives.
    h.set_loss(0.0, 100.0);
    let s0 = h.vehicle_stats(1).await.unwrap();
    let s = wait_for_stats(&h, 1, |s| s.lost_out >= s0.lost_out + 3).await;
    assert_eq!(
        s.datagrams_out, s0.datagrams_out,
        "nothing sent while outgoing loss is 100 %"
    );
    let sent_before = s.datagrams_out;
    h.set_loss(0.0, 0.0);
    assert!(
        recv_until(&client, |_, m| matches!(m, MavMessage::HEARTBEAT(_)))
            .await
            .is_some()
    );
    assert!(h.vehicle_stats(1).await.unwrap().datagrams_out > sent_before);

    // Kill: silence.
    assert!(h.kill(1));
    assert!(!h.snapshot(1).await.unwrap().alive);
    let out_at_kill = h.vehicle_stats(1).await.unwrap().datagrams_out;
    // Reboot brings it back, disarmed, heartbeating again.
    assert!(h.reboot(1));
    assert!(!h.kill(9), "no vehicle 9");
    let s = wait_for_stats(&h, 1, |s| s.datagrams_out > out_at_kill).await;
    assert!(s.datagrams_out > out_at_kill);
    let snap = h.snapshot(1).await.unwrap();
    assert!(snap.alive && !snap.armed);
    h.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scheduled_kill_silences_a_vehicle_at_its_time() {
    let client = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    let cfg = FleetConfig {
        vehicles: 1,
        personality: Personality::Px4,
        listen_base: 0,
        send_base: client.local_addr().unwrap().port(),
        bind: LOCALHOST,
        kills: vec![(1, Duration::from_millis(300))],
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    let deadline = Instant::now() + PATIENCE;
    while h.snapshot(1).await.unwrap().alive {
        assert!(Instant::now() < deadline, "never killed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(h.elapsed() >= Duration::from_millis(300));
    h.shutdown().await;
}

#[test]
fn overlapping_ranges_are_refused_naming_bases_that_work() {
    let cfg = FleetConfig {
        vehicles: 41,
        ..FleetConfig::default()
    };
    let err = cfg.validate().unwrap_err();
    let SitlError::Config(msg) = err else {
        panic!("not a config error")
    };
    assert!(
        msg.contains("overlap") && msg.contains("--listen-base"),
        "{msg}"
    );
    // The suggestion itself works.
    let suggested: u16 = msg
        .rsplit("--listen-base ")
        .next()
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|t| t.parse().ok())
        .unwrap();
    let cfg = FleetConfig {
        vehicles: 41,
        listen_base: suggested,
        ..FleetConfig::default()
    };
    assert!(cfg.validate().is_ok());
    assert!(FleetConfig {
        vehicles: 40,
        ..FleetConfig::default()
    }
    .validate()
    .is_ok());
    assert!(FleetConfig {
        vehicles: 255,
        listen_base: 20000,
        send_base: 21000,
        ..FleetConfig::default()
    }
    .validate()
    .is_err());
    assert!(FleetConfig {
        vehicles: 200,
        listen_base: 20000,
        send_base: 21000,
        ..FleetConfig::default()
    }
    .validate()
    .is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latency_delays_both_directions_and_incoming_loss_drops_commands() {
    let cfg = FleetConfig {
        vehicles: 1,
        personality: Personality::ArduPilot,
        listen_base: 0,
        send_base: 1,
        bind: LOCALHOST,
        latency: Duration::from_millis(150),
        ..FleetConfig::default()
    };
    let h = Fleet::spawn(cfg).await.unwrap();
    let vehicle = h.local_addrs()[0];
    let c = UdpSocket::bind((LOCALHOST, 0)).await.unwrap();
    let t0 = Instant::now();
    c.send_to(&frame(&arm(1)), vehicle).await.unwrap();
    assert!(
        recv_until(&c, |_, m| matches!(m, MavMessage::COMMAND_ACK(_)))
            .await
            .is_some()
    );
    assert!(
        t0.elapsed() >= Duration::from_millis(300),
        "round trip {:?}",
        t0.elapsed()
    );
    assert!(h.snapshot(1).await.unwrap().armed);

    // Every incoming datagram lost: a disarm never arrives.
    h.set_latency(Duration::ZERO);
    h.set_loss(100.0, 0.0);
    let disarm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 0.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let before = h.vehicle_stats(1).await.unwrap().lost_in;
    for _ in 0..5 {
        c.send_to(&frame(&disarm), vehicle).await.unwrap();
    }
    wait_for_stats(&h, 1, |s| s.lost_in >= before + 5).await;
    assert!(
        h.snapshot(1).await.unwrap().armed,
        "no lost command took effect"
    );
    h.shutdown().await;
}
