//! `formationd check --live`: connect to every configured vehicle and
//! print what it says about itself (system id, autopilot, mode, armed,
//! origin and failsafe parameters), commanding nothing.
//!
//! It only sends our heartbeat, `MAV_CMD_REQUEST_MESSAGE` for
//! `GPS_GLOBAL_ORIGIN` and `PARAM_REQUEST_READ`s: requests for data, never a
//! mode change, an arm or a setpoint.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavParamType, COMMAND_LONG_DATA,
    PARAM_REQUEST_READ_DATA,
};
use mavlink::MavHeader;
use tokio::net::UdpSocket;

use crate::config::{Config, Connection};
use crate::link::{decode_datagram, endpoints, LinkError};
use crate::safety::{assess_failsafe, FailsafeParams};
use crate::vehicle::{companion_heartbeat, Autopilot, FlightMode, COMPANION_COMPONENT_ID};

/// How long to wait for each vehicle's answers.
pub const PROBE_TIME: Duration = Duration::from_secs(4);

fn param_id(name: &str) -> mavlink::types::CharArray<16> {
    mavlink::types::CharArray::from(name)
}

fn param_value(ap: Autopilot, ty: MavParamType, raw: f32) -> f64 {
    let int = matches!(
        ty,
        MavParamType::MAV_PARAM_TYPE_INT32
            | MavParamType::MAV_PARAM_TYPE_UINT32
            | MavParamType::MAV_PARAM_TYPE_INT16
            | MavParamType::MAV_PARAM_TYPE_UINT16
            | MavParamType::MAV_PARAM_TYPE_INT8
            | MavParamType::MAV_PARAM_TYPE_UINT8
    );
    match (ap, int) {
        // PX4 sends integers bytewise in the float field.
        (Autopilot::Px4, true) => raw.to_bits() as i32 as f64,
        _ => raw as f64,
    }
}

/// Probe every vehicle; the text to print.
pub async fn probe(config: &Config) -> Result<String, LinkError> {
    let flight = config
        .flight
        .as_ref()
        .ok_or_else(|| LinkError::NotAFlight(config.source.display().to_string()))?;
    let mut out = String::new();
    for v in &flight.vehicles {
        let (bind, mut remote): (SocketAddr, Option<SocketAddr>) = endpoints(&v.connection);
        let sock = UdpSocket::bind(bind)
            .await
            .map_err(|source| LinkError::Bind {
                what: format!("the link of {}", v.name),
                addr: bind.to_string(),
                source,
            })?;
        let header = MavHeader {
            system_id: v.sysid as u32,
            component_id: COMPANION_COMPONENT_ID,
            sequence: 0,
        };
        let send = |msg: MavMessage| {
            let mut buf = Vec::new();
            let _ = mavlink::write_v2_msg(&mut buf, header, &msg);
            buf
        };
        let hb = send(companion_heartbeat());
        let start = Instant::now();
        let mut buf = vec![0u8; 65536];
        let mut seen: Option<(u32, u8, Autopilot, u32, bool)> = None;
        let mut origin: Option<(i32, i32, i32)> = None;
        let mut params: Vec<(String, f64)> = Vec::new();
        let mut asked = false;
        let mut last_hb = None::<Instant>;
        while start.elapsed() < PROBE_TIME {
            if let Some(r) = remote {
                if last_hb.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                    let _ = sock.send_to(&hb, r).await;
                    last_hb = Some(Instant::now());
                }
            }
            if let (Some((sysid, comp, ap, _, _)), Some(r), false) = (seen, remote, asked) {
                asked = true;
                let target = sysid.min(255) as u8;
                let req = send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: 49.0,
                    param2: 0.0,
                    param3: 0.0,
                    param4: 0.0,
                    param5: 0.0,
                    param6: 0.0,
                    param7: 0.0,
                    command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    target_system: target,
                    target_component: comp,
                    confirmation: 0,
                }));
                let _ = sock.send_to(&req, r).await;
                let names: &[&str] = match ap {
                    Autopilot::Px4 => &["COM_OF_LOSS_T", "COM_OBL_RC_ACT"],
                    Autopilot::ArduPilot => &["GUID_TIMEOUT"],
                };
                for name in names {
                    let m = send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                        param_index: -1,
                        target_system: target,
                        target_component: comp,
                        param_id: param_id(name),
                    }));
                    let _ = sock.send_to(&m, r).await;
                }
            }
            let wait = Duration::from_millis(200);
            let Ok(Ok((n, from))) = tokio::time::timeout(wait, sock.recv_from(&mut buf)).await
            else {
                continue;
            };
            if remote.is_none() || matches!(v.connection, Connection::UdpIn(_)) {
                remote = Some(from);
            }
            let mut msgs = Vec::new();
            decode_datagram(&buf[..n], |h, m| msgs.push((h, m)));
            for (h, m) in msgs {
                match m {
                    MavMessage::HEARTBEAT(hb) => {
                        let ap = match hb.autopilot {
                            MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Autopilot::ArduPilot,
                            _ => continue,
                        };
                        let armed = hb
                            .base_mode
                            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                        seen = Some((h.system_id, h.component_id, ap, hb.custom_mode, armed));
                    }
                    MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                        origin = Some((o.latitude, o.longitude, o.altitude));
                    }
                    MavMessage::PARAM_VALUE(p) => {
                        if let Some((_, _, ap, _, _)) = seen {
                            let name = p
                                .param_id
                                .to_str()
                                .unwrap_or("?")
                                .trim_end_matches('\0')
                                .to_string();
                            if !params.iter().any(|(n, _)| *n == name) {
                                params.push((name, param_value(ap, p.param_type, p.param_value)));
                            }
                        }
                    }
                    _ => {}
                }
            }
            let want = match seen.map(|s| s.2) {
                Some(Autopilot::Px4) => 2,
                Some(Autopilot::ArduPilot) => 1,
                None => usize::MAX,
            };
            if origin.is_some() && params.len() >= want {
                break;
            }
        }
        out += &format!("{} (configured system {}):\n", v.name, v.sysid);
        match seen {
            None => out +=
                "  no autopilot heartbeat within 4 s: check the link and the connection string\n",
            Some((sysid, comp, ap, mode, armed)) => {
                out += &format!(
                    "  {} system {sysid} component {comp}{}, mode {}, {}\n",
                    ap.name(),
                    if sysid != v.sysid as u32 {
                        " (MISMATCH with the configuration)"
                    } else {
                        ""
                    },
                    FlightMode::decode(ap, mode).describe(ap),
                    if armed { "armed" } else { "disarmed" }
                );
                match origin {
                    Some((lat, lon, alt)) => {
                        out += &format!(
                            "  GPS origin: lat {:.7} lon {:.7} alt {:.3} m\n",
                            lat as f64 * 1e-7,
                            lon as f64 * 1e-7,
                            alt as f64 * 1e-3
                        )
                    }
                    None => out += "  GPS origin: not reported\n",
                }
                for (name, value) in &params {
                    out += &format!("  {name} = {value}\n");
                }
                let get = |n: &str| params.iter().find(|(k, _)| k == n).map(|(_, v)| *v);
                let fp = match ap {
                    Autopilot::Px4 => FailsafeParams::Px4 {
                        com_of_loss_t: get("COM_OF_LOSS_T").map(|v| v as f32),
                        com_obl_rc_act: get("COM_OBL_RC_ACT").map(|v| v as i32),
                    },
                    Autopilot::ArduPilot => FailsafeParams::ArduPilot {
                        guid_timeout: get("GUID_TIMEOUT").map(|v| v as f32),
                    },
                };
                let r = assess_failsafe(&fp, config.formation.v_max);
                out += &format!(
                    "  if the daemon dies: {}{}\n",
                    r.after_s
                        .map(|t| format!("after {t:.1} s, "))
                        .unwrap_or_default(),
                    r.action
                );
                for w in &r.warnings {
                    out += &format!("  warning: {w}\n");
                }
                if params.is_empty() {
                    out += "  failsafe parameters: not reported\n";
                }
            }
        }
    }
    Ok(out)
}
