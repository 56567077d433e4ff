#!/usr/bin/env python3
"""Interop check of `formationd sitl` with pymavlink, an independent MAVLink
implementation.

Run by the Rust integration test `tests/sitl_interop.rs` against a running
`formationd sitl --vehicles 2 --spacing 5 ...` fleet:

    sitl_interop.py --personality px4|ardupilot --listen-base L --send-base S \
                    --spacing 5 --origin LAT,LON,ALT

It connects the way ground stations connect to each autopilot's SITL:

- PX4 sends to a fixed port: listen there (udpin on send_base + i); replies
  go back to the vehicle's own port, the last sender.
- ArduPilot answers whoever last talked to it: send to it (udpout to
  listen_base + i) first.

Every wait is bounded. Exit status 0 when every check passed, 1 otherwise;
each check prints one line.
"""

import argparse
import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

PX4_AUTOPILOT = 12
ARDUPILOT_AUTOPILOT = 3
VELOCITY_ONLY = 3527
FORCE_DISARM = 21196
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1

FAILURES = []


def check(cond, what):
    print(("PASS " if cond else "FAIL ") + what, flush=True)
    if not cond:
        FAILURES.append(what)
    return cond


def px4_mode(main, sub=0):
    return (main << 16) | (sub << 24)


# --- the projections, written here independently of the Rust code ---------

def px4_ne(ref, pt):
    """PX4 map_projection_project: azimuthal equidistant, R = 6371000 m."""
    r = 6371000.0
    lat0, lon0 = math.radians(ref[0]), math.radians(ref[1])
    lat, lon = math.radians(pt[0]), math.radians(pt[1])
    cos_dlon = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_dlon))
    c = math.acos(arg)
    k = c / math.sin(c) if c > 0 else 1.0
    n = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_dlon) * r
    e = k * math.cos(lat) * math.sin(lon - lon0) * r
    return n, e


def ardupilot_ne(ref, pt):
    """ArduPilot get_distance_NE: 0.011131884502145034 m per 1e-7 degree."""
    scale = 0.011131884502145034
    n = (pt[0] - ref[0]) * 1e7 * scale
    e = (pt[1] - ref[1]) * 1e7 * scale * max(0.01, math.cos(math.radians((pt[0] + ref[0]) / 2)))
    return n, e


# --- a link to one vehicle --------------------------------------------------

class Vehicle:
    def __init__(self, personality, index, listen_base, send_base):
        self.sysid = index + 1
        self.personality = personality
        if personality == "px4":
            self.conn = mavutil.mavlink_connection(
                "udpin:127.0.0.1:%d" % (send_base + index), source_system=255, source_component=190)
        else:
            self.conn = mavutil.mavlink_connection(
                "udpout:127.0.0.1:%d" % (listen_base + index), source_system=255, source_component=190)
        self.log = []  # (local time, message) of everything received
        self.setpoint = None  # (vx, vy, vz) streamed at 20 Hz by pump()
        self.next_setpoint = 0.0
        self.next_heartbeat = 0.0

    def send_heartbeat(self):
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def send_setpoint(self, v):
        self.conn.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
            0, 0, 0, v[0], v[1], v[2], 0, 0, 0, 0, 0)

    def pump(self, seconds, until=None):
        """Receive for `seconds` (or until `until(msg)` is true), keeping the
        setpoint stream and a 1 Hz GCS heartbeat going. Returns the matching
        message or None."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                return None
            if now >= self.next_heartbeat:
                self.send_heartbeat()
                self.next_heartbeat = now + 1.0
            if self.setpoint is not None and now >= self.next_setpoint:
                self.send_setpoint(self.setpoint)
                self.next_setpoint = now + 0.05
            wait = min(end, self.next_heartbeat, self.next_setpoint if self.setpoint else end) - now
            msg = self.conn.recv_match(blocking=True, timeout=max(0.001, min(wait, 0.05)))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.sysid:
                continue
            self.log.append((time.monotonic(), msg))
            if until is not None and until(msg):
                return msg

    def wait(self, mtype, seconds=5.0, pred=None):
        return self.pump(seconds, lambda m: m.get_type() == mtype and (pred is None or pred(m)))

    def command(self, cmd, p1=0, p2=0, p3=0, p4=0, p5=0, p6=0, p7=0, seconds=3.0):
        """Send a COMMAND_LONG and return its COMMAND_ACK's result (None if none came)."""
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, p1, p2, p3, p4, p5, p6, p7)
        ack = self.wait("COMMAND_ACK", seconds, lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def latest(self, mtype):
        for _, m in reversed(self.log):
            if m.get_type() == mtype:
                return m
        return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--personality", choices=["px4", "ardupilot"], required=True)
    ap.add_argument("--listen-base", type=int, required=True)
    ap.add_argument("--send-base", type=int, required=True)
    ap.add_argument("--spacing", type=float, default=5.0)
    args = ap.parse_args()
    px4 = args.personality == "px4"

    v1 = Vehicle(args.personality, 0, args.listen_base, args.send_base)
    v2 = Vehicle(args.personality, 1, args.listen_base, args.send_base)

    # 1. Heartbeats with the right autopilot and mode encoding.
    for v in (v1, v2):
        hb = v.wait("HEARTBEAT", 5.0)
        if not check(hb is not None, "vehicle %d: heartbeat received" % v.sysid):
            return
        check(hb.autopilot == (PX4_AUTOPILOT if px4 else ARDUPILOT_AUTOPILOT),
              "vehicle %d: autopilot %d" % (v.sysid, hb.autopilot))
        check(hb.type == mavlink.MAV_TYPE_QUADROTOR, "vehicle %d: quadrotor" % v.sysid)
        boot_mode = px4_mode(4, 3) if px4 else 0  # AUTO.LOITER / STABILIZE
        check(hb.custom_mode == boot_mode, "vehicle %d: boot custom_mode %#x" % (v.sysid, hb.custom_mode))
        check(hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED != 0, "custom mode flag")
        check(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0, "disarmed at boot")

    # 2. LOCAL_POSITION_NED at 20 Hz, measured over 5 s.
    r = v1.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000)
    check(r == MAV_RESULT_ACCEPTED, "SET_MESSAGE_INTERVAL acknowledged (%s)" % r)
    v1.pump(0.5)
    t0 = time.monotonic()
    v1.pump(5.0)
    n = sum(1 for t, m in v1.log if t >= t0 and m.get_type() == "LOCAL_POSITION_NED")
    rate = n / 5.0
    check(abs(rate - 20.0) <= 0.25 * 20.0, "LOCAL_POSITION_NED at %.1f Hz (asked 20)" % rate)

    # 3. Origins apart by the spawn offset, by the autopilot's own projection.
    origins = []
    for v in (v1, v2):
        r = v.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        check(r == MAV_RESULT_ACCEPTED, "vehicle %d: REQUEST_MESSAGE GPS_GLOBAL_ORIGIN acknowledged" % v.sysid)
        o = v.latest("GPS_GLOBAL_ORIGIN") or v.wait("GPS_GLOBAL_ORIGIN", 3.0)
        if not check(o is not None, "vehicle %d: GPS_GLOBAL_ORIGIN received" % v.sysid):
            return
        origins.append((o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3))
    n, e = (px4_ne if px4 else ardupilot_ne)(origins[0], origins[1])
    check(abs(n) < 0.05 and abs(e - args.spacing) < 0.05,
          "origins %.3f m north, %.3f m east apart (spawn offset %.1f m east)" % (n, e, args.spacing))
    check(abs(origins[0][2] - origins[1][2]) < 0.01, "origins at the same altitude")
    lp1, lp2 = v1.latest("LOCAL_POSITION_NED"), v2.wait("LOCAL_POSITION_NED", 3.0)
    if lp1 is not None and lp2 is not None:
        check(abs(lp1.y - lp2.y) < 0.01, "both report local east %.2f / %.2f: the shared-frame trap" % (lp1.y, lp2.y))

    # 3b. Every COMMAND_LONG is answered: unknown ones, in or outside the
    # common dialect, with MAV_RESULT_UNSUPPORTED (3).
    for cmd in (mavlink.MAV_CMD_DO_CHANGE_SPEED, 42999):
        r = v1.command(cmd)
        check(r == 3, "command %d answered UNSUPPORTED (%s)" % (cmd, r))

    # 4. A parameter.
    name, expect = ("COM_OF_LOSS_T", 1.0) if px4 else ("GUID_TIMEOUT", 3.0)
    v1.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    pv = v1.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    check(pv is not None and abs(pv.param_value - expect) < 1e-6
          and pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32,
          "parameter %s = %s" % (name, None if pv is None else pv.param_value))

    # 5. Arm and take off.
    if px4:
        r = v1.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        check(r == MAV_RESULT_TEMPORARILY_REJECTED, "OFFBOARD refused without a setpoint stream (%s)" % r)
        v1.setpoint = (0.0, 0.0, 0.0)
        v1.pump(1.0)
        check(v1.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV_RESULT_ACCEPTED, "armed")
        check(v1.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == MAV_RESULT_ACCEPTED, "OFFBOARD accepted with a stream")
        v1.setpoint = (0.0, 0.0, -2.0)
        v1.pump(2.5)
        hb = v1.wait("HEARTBEAT", 2.0)
        check(hb is not None and hb.custom_mode == px4_mode(6)
              and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED != 0, "heartbeat says armed, OFFBOARD")
    else:
        check(v1.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == MAV_RESULT_ACCEPTED, "GUIDED")
        check(v1.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV_RESULT_ACCEPTED, "armed")
        check(v1.command(mavlink.MAV_CMD_NAV_TAKEOFF, p7=5.0) == MAV_RESULT_ACCEPTED, "NAV_TAKEOFF to 5 m accepted")
        up = v1.wait("LOCAL_POSITION_NED", 15.0, lambda m: m.z < -4.5)
        check(up is not None, "climbed to within 10 % of 5 m")
        hb = v1.wait("HEARTBEAT", 2.0)
        check(hb is not None and hb.custom_mode == 4
              and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED != 0, "heartbeat says armed, GUIDED")
    # Settle: hover with zero velocity setpoints before measuring.
    v1.setpoint = (0.0, 0.0, 0.0)
    v1.pump(1.5)
    start = v1.wait("LOCAL_POSITION_NED", 2.0)
    check(start is not None and start.z < -2.0, "airborne (z = %s)" % (None if start is None else start.z))

    # 6. Velocity setpoints move it the commanded way in its local frame.
    cmd = (2.0, 0.0, 0.0) if px4 else (0.0, 2.0, 0.0)
    v1.setpoint = cmd
    v1.pump(3.0)
    end = v1.wait("LOCAL_POSITION_NED", 2.0)
    if start is not None and end is not None:
        dn, de, dd = end.x - start.x, end.y - start.y, end.z - start.z
        moved_ok = (dn > 3.0 and abs(de) < 0.5) if px4 else (de > 3.0 and abs(dn) < 0.5)
        check(moved_ok and abs(dd) < 0.5, "moved %.2f N, %.2f E, %.2f D for setpoint %s" % (dn, de, dd, cmd))
        check(abs(end.vx - cmd[0]) < 0.3 and abs(end.vy - cmd[1]) < 0.3,
              "velocity %.2f, %.2f tracks the setpoint" % (end.vx, end.vy))

    # 7. Stop streaming: the failsafe.
    v1.setpoint = None
    t_stop = time.monotonic()
    if px4:
        hb = v1.wait("HEARTBEAT", 5.0, lambda m: m.custom_mode == px4_mode(4, 3))
        check(hb is not None, "fell back to AUTO.LOITER after COM_OF_LOSS_T")
        if hb is not None:
            check(time.monotonic() - t_stop >= 0.9, "not before COM_OF_LOSS_T (%.2f s)" % (time.monotonic() - t_stop))
        texts = [m.text for _, m in v1.log if m.get_type() == "STATUSTEXT"]
        check(any("ailsafe" in t for t in texts), "STATUSTEXT tells of the failsafe: %s" % texts[-3:])
    else:
        still = v1.wait("LOCAL_POSITION_NED", 2.5)
        check(still is not None and abs(still.vy - 2.0) < 0.3, "still flying before GUID_TIMEOUT")
        stopped = v1.wait("LOCAL_POSITION_NED", 6.0, lambda m: abs(m.vx) < 0.1 and abs(m.vy) < 0.1)
        check(stopped is not None, "stopped after GUID_TIMEOUT")
        if stopped is not None:
            check(time.monotonic() - t_stop >= 2.9, "not before 3 s (%.2f s)" % (time.monotonic() - t_stop))
        hb = v1.wait("HEARTBEAT", 2.0)
        check(hb is not None and hb.custom_mode == 4, "still GUIDED")
        texts = [m.text for _, m in v1.log if m.get_type() == "STATUSTEXT"]
        check(any("timeout" in t for t in texts), "STATUSTEXT tells of the stop: %s" % texts[-3:])

    # 8. Disarm in flight is refused without force; land.
    r = v1.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    check(r is not None and r != MAV_RESULT_ACCEPTED, "disarm in flight refused (%s)" % r)
    r = v1.command(mavlink.MAV_CMD_NAV_LAND)
    check(r == MAV_RESULT_ACCEPTED, "NAV_LAND accepted")


if __name__ == "__main__":
    try:
        main()
    except Exception as e:  # a crash is a failure, with its reason
        check(False, "exception: %r" % (e,))
    print("%s: %d failed" % (sys.argv[0], len(FAILURES)), flush=True)
    sys.exit(1 if FAILURES else 0)
