//! Benchmarks of the fleet field tick (SPEC section 6) and of the MAVLink
//! encode/decode of the messages the daemon handles.
//!
//! Run with `cargo bench --bench field` (results in `BENCHMARKS.md`). The
//! fleet is SPEC 6's: `N` agents at random on a sphere of
//! `r_star = dr_avoid sqrt(N) / 2` (a quarter of its capacity), `dr_avoid =
//! 3` m, `dr_in = dr_out = 2` m, `r_spacing = auto = sqrt(4 pi T / N)`.
//! One thread. At N = 10,000 the naive tick takes about 0.2 s, so that
//! size gets 10 samples (flat sampling) instead of 100.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, SamplingMode, Throughput};
use formationd::field::{fleet_tick_naive, Dispersion, FieldParams, FleetGrid, Shape, Terms, Vec3};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    PositionTargetTypemask, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{MavHeader, MavlinkReader};

/// A fixed xorshift64 so the fleet is the same on every run.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// SPEC section 6's fleet of `n` agents, uniformly at random on the sphere.
fn spec6_fleet(n: usize) -> (FieldParams, Vec<(u32, Vec3)>) {
    let dr_avoid = 3.0;
    let r_star = dr_avoid * (n as f64).sqrt() / 2.0;
    let shape = Shape {
        r_star,
        gamma: 1.0,
        lambda: 1.0,
        dr_in: 2.0,
        dr_out: 2.0,
    };
    let params = FieldParams {
        shape,
        dr_avoid,
        r_spacing: shape.auto_spacing(n),
        gain: 1.0,
        v_max: 2.0,
        dispersion: Dispersion::Surface,
        feedforward: false,
        avoid_priority: true,
        held: None,
    };
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ n as u64);
    let agents = (0..n)
        .map(|i| {
            let z = 2.0 * rng.unit() - 1.0;
            let phi = 2.0 * std::f64::consts::PI * rng.unit();
            let s = (1.0 - z * z).sqrt();
            (
                i as u32 + 1,
                Vec3::new(s * phi.cos(), s * phi.sin(), z) * r_star,
            )
        })
        .collect();
    (params, agents)
}

fn fleet_tick(c: &mut Criterion) {
    let mut group = c.benchmark_group("fleet_tick");
    for n in [10usize, 100, 1_000, 10_000] {
        let (params, agents) = spec6_fleet(n);
        group.throughput(Throughput::Elements(n as u64));
        if n >= 10_000 {
            group.sample_size(10);
            group.sampling_mode(SamplingMode::Flat);
            group.measurement_time(Duration::from_secs(12));
        }
        let mut grid = FleetGrid::new();
        let mut out: Vec<Terms> = Vec::with_capacity(n);
        // The two paths must agree before either is timed.
        grid.tick_into(
            &params,
            &agents,
            Vec3::zeros(),
            Vec3::zeros(),
            &[],
            &mut out,
        );
        assert_eq!(
            out,
            fleet_tick_naive(&params, &agents, Vec3::zeros(), Vec3::zeros(), &[])
        );
        group.bench_with_input(BenchmarkId::new("grid", n), &n, |b, _| {
            b.iter(|| {
                grid.tick_into(
                    black_box(&params),
                    black_box(&agents),
                    Vec3::zeros(),
                    Vec3::zeros(),
                    &[],
                    &mut out,
                );
                black_box(&out);
            })
        });
        group.bench_with_input(BenchmarkId::new("naive", n), &n, |b, _| {
            b.iter(|| {
                black_box(fleet_tick_naive(
                    black_box(&params),
                    black_box(&agents),
                    Vec3::zeros(),
                    Vec3::zeros(),
                    &[],
                ))
            })
        });
    }
    group.finish();
}

/// The messages the daemon reads and sends (SPEC section 3), as it fills them.
fn messages() -> Vec<(&'static str, MavMessage)> {
    vec![
        (
            "LOCAL_POSITION_NED",
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 123_456,
                x: 12.5,
                y: -3.25,
                z: -10.0,
                vx: 0.5,
                vy: -0.25,
                vz: 0.0,
            }),
        ),
        (
            "SET_POSITION_TARGET_LOCAL_NED",
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 123_456,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                vx: 1.25,
                vy: -0.5,
                vz: 0.125,
                afx: 0.0,
                afy: 0.0,
                afz: 0.0,
                yaw: 0.0,
                yaw_rate: 0.0,
                type_mask: PositionTargetTypemask::from_bits_truncate(3527),
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            }),
        ),
        (
            "HEARTBEAT",
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 6 << 16,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
        ),
        (
            "COMMAND_LONG",
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: 1.0,
                param2: 6.0,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                target_system: 1,
                target_component: 1,
                confirmation: 0,
            }),
        ),
        (
            "COMMAND_ACK",
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_ACCEPTED,
            }),
        ),
    ]
}

fn mavlink_codec(c: &mut Criterion) {
    let header = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 7,
    };
    let mut encode = c.benchmark_group("mavlink_encode");
    for (name, msg) in messages() {
        let mut buf = Vec::with_capacity(512);
        encode.bench_function(name, |b| {
            b.iter(|| {
                buf.clear();
                mavlink::write_v2_msg(&mut buf, black_box(header), black_box(&msg)).unwrap();
                black_box(&buf);
            })
        });
    }
    encode.finish();

    let mut decode = c.benchmark_group("mavlink_decode");
    for (name, msg) in messages() {
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, header, &msg).unwrap();
        // Decoding gives back what was encoded before anything is timed.
        let (h, back) = MavlinkReader::new(&bytes[..])
            .read_any_message::<MavMessage>()
            .unwrap();
        assert_eq!((h, &back), (header, &msg));
        decode.bench_function(name, |b| {
            b.iter(|| {
                black_box(
                    MavlinkReader::new(black_box(&bytes[..]))
                        .read_any_message::<MavMessage>()
                        .unwrap(),
                )
            })
        });
    }
    decode.finish();
}

// criterion's `criterion_main!` written out, so that every item has a doc line.
/// Run both groups; arguments as criterion takes them (a name filter, `--quick`, ...).
fn main() {
    let mut c = Criterion::default().configure_from_args();
    fleet_tick(&mut c);
    mavlink_codec(&mut c);
    c.final_summary();
}
