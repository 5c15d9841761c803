"""Soak: a long flight of the real flight loop against the mock over a faulty link (issue 5).

    .venv/bin/python benchmarks/soak.py [--steps 10000] [--flavour px4|ardupilot]
        [--loss 0.2] [--latency 50] [--jitter 30] [--duplicate 0.05] [--reorder 0]
        [--drops 3] [--drop-len 5] [--seed 1] [--mission FILE] [--json]

Not a unit test (minutes, not seconds). The mock runs in a thread of this process with
``sim.sitl.faults`` on both directions; ``--drops`` link drops of ``--drop-len`` seconds are
started at evenly spaced steps (so they fall inside the flight whatever its speed). The loop is
``planner.flight.loop.run_steps`` (learner, gates, bridge, decision log, .tlog), as
``planner fly`` runs it. It reports:

- ``completed``: the whole step budget flown without an exception (else the error and step);
- ``steps_counted_twice``: decision-log step numbers that repeat (0 expected), and gaps;
- ``wrong_cells``: steps after which the planner's cell (the outcome it applied) differs from
  the mock's actual cell at that moment (0 expected);
- ``finds``: patients the mock's detector reported at an arrival vs those the planner kept;
- ``retries`` (bridge resends), ``failsafes`` (mock: PX4 offboard-loss holds, battery) and the
  bridge's link/watchdog counters; the fault counters of the link.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.errors import LinkLost  # noqa: E402
from planner.flight.connect import connect  # noqa: E402
from planner.flight.decision_log import DecisionLog  # noqa: E402
from planner.flight.loop import FlyOptions, flight_config, run_steps, vehicle_senses  # noqa: E402
from planner.flight.state import FlightState, make_flight_learner  # noqa: E402
from planner.mission import load_mission  # noqa: E402
from sim.sitl import MockAutopilot  # noqa: E402
from sim.sitl.faults import FaultSettings  # noqa: E402

KEY = hashlib.sha256(b"soak passphrase").digest()
WRONG = hashlib.sha256(b"an attacker's guess").digest()
ATTACKER_SYSID = 254


replayed = [0]


def attack(port: int, stop: threading.Event, sent: list[int], captured: list[bytes]) -> None:
    """Unsigned and wrongly signed setpoints and commands at 20 Hz (system 254, so any that got
    through would be seen; a force-disarm among them), plus replays of genuine signed datagrams
    the bridge sent (``captured``: as a radio eavesdropper would record them)."""
    from pymavlink.dialects.v20 import ardupilotmega as ml

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plain = ml.MAVLink(None, srcSystem=ATTACKER_SYSID, srcComponent=190)
    forged = ml.MAVLink(None, srcSystem=ATTACKER_SYSID, srcComponent=190)
    forged.signing.secret_key = WRONG
    forged.signing.sign_outgoing = True
    forged.signing.timestamp = int((time.time() - 1420070400) * 1e5) + 10**9  # far future
    try:
        while not stop.wait(0.05):
            for mav in (plain, forged):
                for msg in (
                    mav.set_position_target_local_ned_encode(
                        0, 1, 1, 1, 0xDF8, 190.0, 190.0, -15, 0, 0, 0, 0, 0, 0, 0, 0
                    ),
                    mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
                ):
                    pkt = bytes(msg.pack(mav))
                    s.sendto(pkt, ("127.0.0.1", port))
                    sent[0] += 1
            if captured:
                s.sendto(captured[sent[0] % len(captured)], ("127.0.0.1", port))
                sent[0] += 1
                replayed[0] += 1
    finally:
        s.close()


class WallBudget(Exception):
    """The soak's time budget ran out (``--max-wall-s``): a partial report."""


class Tap:
    """Between the flight loop and the vehicle: starts the drops, checks each step's cell against
    the mock's truth, times the steps."""

    def __init__(
        self,
        vehicle: Any,
        mock: MockAutopilot,
        state: FlightState,
        drop_steps: list[int],
        drop_len: float,
    ) -> None:
        self.v = vehicle
        self.state = state
        self.mock = mock
        self.drop_steps = sorted(drop_steps)
        self.drop_len = drop_len
        self.calls = 0
        self.wrong: list[dict[str, Any]] = []
        self.drops_started: list[tuple[int, float]] = []
        self.slowest_s = 0.0
        self.last_setpoint_step = 0
        self.reasons: Counter[str] = Counter()
        self.odd: list[dict[str, Any]] = []  # no_progress / vehicle_refused: the mock's view

    deadline = float("inf")

    def goto_cell(self, x: int, y: int) -> Any:
        if time.monotonic() > self.deadline:
            raise WallBudget(f"--max-wall-s reached after {self.state.step} steps")
        self.calls += 1
        step = self.state.step + 1  # the step this setpoint is for
        if self.drop_steps and step >= self.drop_steps[0]:
            self.drop_steps.pop(0)
            now = self.mock.autopilot.clock()
            self.mock.link.drop_for(self.drop_len, now)  # type: ignore[union-attr]
            self.drops_started.append((step, now))
        t0 = time.monotonic()
        out = self.v.goto_cell(x, y)
        dt = time.monotonic() - t0
        self.slowest_s = max(self.slowest_s, dt)
        ap = self.mock.autopilot
        truth = ap.cell()
        self.last_setpoint_step = step
        reason = getattr(out, "reason", "") or ("moved" if out.moved else "bump")
        self.reasons[reason] += 1
        if reason in ("no_progress", "vehicle_refused") and len(self.odd) < 5:
            w = ap.w
            self.odd.append(
                {"step": step, "reason": reason, "target": [x, y], "mock_cell": list(truth),
                 "mock_goal": [ap.goal % w, ap.goal // w], "mock_refused": ap._refused,
                 "mock_mode": ap.mode, "target_blocked_in_truth": bool(ap.obst[y * w + x])
                 if 0 <= x < w and 0 <= y < ap.h else None}
            )  # fmt: skip
        if (int(out.cell[0]), int(out.cell[1])) != truth:
            self.wrong.append(
                {"step": step, "believed": list(out.cell), "truth": list(truth),
                 "target": [x, y], "reason": getattr(out, "reason", "")}
            )  # fmt: skip
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.v, name)


def soak(a: argparse.Namespace) -> dict[str, Any]:
    m = load_mission(a.mission)
    m = m.replace(
        search=type(m.search)(
            protocol="mission",
            step_budget=a.steps,
            strategy="depth_first",
            leg_steps=a.steps,
            expected_patients=10**6,  # never ends early: the whole budget is flown
        )
    )
    opts = FlyOptions(no_kb=True, seed=a.seed, mock_mode="instant", flavour=a.flavour)
    cfg = flight_config(m, opts)
    state = FlightState(cfg, make_flight_learner(cfg))
    fs = FaultSettings(
        loss=a.loss,
        latency_ms=a.latency,
        jitter_ms=a.jitter,
        duplicate=a.duplicate,
        reorder=a.reorder,
        seed=a.seed,
        drops=((1e9, 1.0),),  # never: only so the link is a FaultLink (drop_for) even when clean
    )
    t = m.truth
    assert t is not None
    mock = MockAutopilot(
        m.truth_map(),
        m.geo_frame(),
        flavour=a.flavour,
        instant=True,
        speed_mps=m.flight.speed_mps,
        seed=t.seed,
        sysid=m.flight.system_id,
        faults=fs,
        gcs_failsafe=a.gcs_failsafe,
        signing_key=KEY if a.signing else None,
    )
    # the mock's detector reports (what the planner could have found)
    ap = mock.autopilot
    reached: dict[int, int] = {}
    orig_arrival = ap._arrival

    def arrival(now: float, detector: bool = True) -> None:
        p = int(ap.patient_of[ap.s])
        if p >= 0 and detector:
            reached.setdefault(p, ap.counters.arrivals)
        orig_arrival(now, detector)

    ap._arrival = arrival  # type: ignore[method-assign]
    # the attacker's frames (system 254) that got past the signature check: must stay 0
    attack_passed = [0]
    orig_ok = ap._signature_ok

    def signature_ok(signing: Any, fr: Any) -> bool:
        ok = orig_ok(signing, fr)
        if ok and fr.sysid == ATTACKER_SYSID:
            attack_passed[0] += 1
        return ok

    ap._signature_ok = signature_ok  # type: ignore[method-assign]
    captured: list[bytes] = []  # genuine datagrams from the bridge, for the replay attack
    orig_receive = ap.receive

    def receive(data: bytes, src: Any = None, now: float | None = None) -> int:
        if a.signing and len(captured) < 50:  # all from the bridge: the attack starts later
            captured.append(bytes(data))
        return orig_receive(data, src, now)

    ap.receive = receive  # type: ignore[method-assign]
    mock.start_in_thread("127.0.0.1:0")
    result: dict[str, Any] = {
        "steps_budget": a.steps,
        "flavour": a.flavour,
        "faults": fs.to_dict(),
        "drops": a.drops,
        "drop_len_s": a.drop_len,
        "mission": m.name,
        "ride_through": a.ride_through,
        "clean_takeoff": a.clean_takeoff,
    }
    error = None
    guards: list[Any] = []
    stop_attack = threading.Event()
    attacks = [0]
    ride: list[dict[str, Any]] = []
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        v = None
        tap = None
        try:
            if a.signing:
                from bridge.vehicle import connect_vehicle
                from planner.flight.connect import bridge_settings, safety_limits

                v = connect_vehicle(
                    mock.url, m.geo_frame(), safety=safety_limits(m), flavour=None,
                    tlog=str(Path(tmp) / "soak.tlog"), arm=True, signing_key=KEY,
                    settings=bridge_settings(m, instant_mock=True), sysid=m.flight.system_id,
                )  # fmt: skip
            else:
                v = connect(m, mock.url, tlog=Path(tmp) / "soak.tlog", mock=True, opts=opts,
                            instant_mock=True)  # fmt: skip
            link = mock.link
            if a.clean_takeoff:  # faults only once flying (see --clean-takeoff)
                link.on = {0: False, 1: False}  # type: ignore[union-attr]
            v.prepare(m.flight.altitude_m)
            link.on = {0: fs.directions != "rx", 1: fs.directions != "tx"}  # type: ignore[union-attr]
            (x, y), nb = vehicle_senses(v)
            state.begin(state.state_of(x, y), nb)
            n = a.steps
            drop_steps = [round(n * (i + 1) / (a.drops + 1)) for i in range(a.drops)]
            tap = Tap(v, mock, state, drop_steps, a.drop_len)
            if a.max_wall_s:
                tap.deadline = time.monotonic() + a.max_wall_s
            if a.signing:
                attacker = threading.Thread(
                    target=attack, args=(mock.port, stop_attack, attacks, captured), daemon=True
                )
                attacker.start()
            log = DecisionLog(Path(tmp) / "decisions.jsonl")
            log.header(cfg.to_dict(), [x, y], mission=m.name, vehicle="mock")
            guard = None
            if not a.ride_through:
                try:  # the flight loop's own link-loss handling (issue 5), as planner fly uses it
                    from planner.flight.linkloss import LinkGuard

                    guard = LinkGuard(
                        tap,
                        m.safety.link_loss_action,
                        m.flight.altitude_m,
                        m.safety.link_timeout_s,
                        log=log,
                    )
                except ImportError:
                    guard = None
            guards.append(guard)
            try:
                while True:
                    try:
                        if guard is not None:
                            run_steps(state, tap, log, guard=guard)
                        else:
                            run_steps(state, tap, log)
                        break
                    except LinkLost as exc:
                        if not a.ride_through:
                            raise
                        # stand-in for the flight loop's link-loss handling (issue 5): the step
                        # in flight was not applied; wait for heartbeats, then fly it again
                        ride.append({"step": state.step + 1, "error": str(exc)})
                        end = time.monotonic() + 30.0
                        while v.last_heartbeat_age_s > 1.5:
                            if time.monotonic() > end:
                                raise
                            v.pump(0.05)  # the bridge reads only when asked
            finally:
                log.close()
        except Exception as exc:  # noqa: BLE001 - the soak reports whatever ended the flight
            error = f"{type(exc).__name__}: {exc}"
            result["traceback_tail"] = traceback.format_exc().strip().splitlines()[-3:]
        finally:
            stop_attack.set()
            wall = time.monotonic() - t_start
            counters = dict(v.counters) if v is not None else {}
            if v is not None:
                try:
                    v.finish("land")
                except Exception as exc:  # noqa: BLE001
                    result["finish_error"] = f"{type(exc).__name__}: {exc}"
                v.close()
            mock.stop()
        steps = []
        dlog = Path(tmp) / "decisions.jsonl"
        if dlog.exists():
            for line in dlog.read_text().splitlines():
                try:
                    r = json.loads(line)
                except ValueError:
                    continue
                if r.get("type") == "step":
                    steps.append(r)
    # cells the planner believes blocked that are free in the truth (a static map): false
    # "blocked" marks can wall the learner in, after which every step is a bump without traffic
    obst = mock.autopilot.obst
    w = cfg.width
    false_blocked = [
        [int(i) % w, int(i) // w]
        for i in range(cfg.n_states)
        if state.sensed[i] == 1 and not obst[i]
    ]
    fx, fy = state.xy(state.s)
    walled = all(
        not state.in_grid(fx + dx, fy + dy) or state.blocked(state.state_of(fx + dx, fy + dy))
        for dx, dy in ((0, 1), (0, -1), (-1, 0), (1, 0))
    )
    nums = [r["step"] for r in steps]
    twice = sum(c - 1 for c in Counter(nums).values() if c > 1)
    gaps = sum(1 for p, q in zip(nums, nums[1:], strict=False) if q != p + 1)
    c = mock.counters
    kept = sorted(p for p in reached if p in state.found)
    result.update(
        completed=error is None and state.step >= a.steps,
        stopped_by_wall_budget=bool(error and error.startswith("WallBudget")),
        error=error,
        steps_flown=state.step,
        setpoint_steps=tap.calls if tap else 0,
        steps_counted_twice=twice,
        step_gaps=gaps,
        wrong_cells=len(tap.wrong) if tap else None,
        wrong_cell_examples=(tap.wrong[:5] if tap else []),
        finds_reported_by_mock=sorted(reached),
        finds_kept=kept,
        finds_lost=sorted(p for p in reached if p not in state.found),
        # a find recorded at a cell that is not the patient's (a late detector message
        # attributed to the next cell): 0 expected
        finds_at_wrong_cell=[
            f
            for f in state.finds
            for pid in f["patients"]
            if int(mock.autopilot.patient_of[f["cell"][1] * w + f["cell"][0]]) != pid
        ],
        retries=counters.get("retries"),
        step_outcomes=dict(tap.reasons) if tap else {},
        refused_or_stuck_examples=tap.odd if tap else [],
        last_setpoint_step=tap.last_setpoint_step if tap else None,
        false_blocked_cells=false_blocked,
        walled_in_at_end=walled,
        final_cell=[fx, fy],
        bridge_counters={k: v2 for k, v2 in counters.items() if k != "gate_refusals"},
        mock_counters={
            k: getattr(c, k)
            for k in (
                "setpoints_received",
                "setpoints_accepted",
                "setpoints_ignored",
                "keepalives",
                "moves",
                "bumps",
                "rx_bad_crc",
                "rx_errors",
                "commands",
            )
        },  # fmt: skip
        mock_failsafes=c.failsafes,
        mock_battery_failsafes=c.battery_failsafes,
        mock_gcs_failsafes=c.gcs_failsafes,
        mock_final_mode=mock.autopilot.mode,
        ride_through_link_losses=ride if a.ride_through else None,
        link_guard=(
            guards[0].stats()
            if guards and guards[0] is not None and hasattr(guards[0], "stats")
            else None
        ),  # fmt: skip
        drops_started_at_steps=[s for s, _ in tap.drops_started] if tap else [],
        slowest_step_s=round(tap.slowest_s, 3) if tap else None,
        wall_s=round(wall, 1),
        steps_per_s=round(state.step / wall, 2) if wall > 0 else None,
        link={k: v2 for k, v2 in c.as_dict().items() if k.startswith("fault_")},
        signing=(
            {
                "attack_frames_sent": attacks[0],
                "of_which_replays_of_genuine_datagrams": replayed[0],
                "attack_frames_accepted": attack_passed[0],
                **{k: v2 for k, v2 in c.as_dict().items() if k.startswith("sig")},
                "bridge": getattr(getattr(v, "link", None), "signing_counts", None),
            }
            if a.signing
            else None
        ),
    )
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="ardupilot")
    p.add_argument("--loss", type=float, default=0.2)
    p.add_argument("--latency", type=float, default=50.0)
    p.add_argument("--jitter", type=float, default=30.0)
    p.add_argument("--duplicate", type=float, default=0.05)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--drops", type=int, default=3)
    p.add_argument("--drop-len", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mission", default=str(ROOT / "missions" / "quake_a.yaml"))
    p.add_argument(
        "--ride-through",
        action="store_true",
        help="instead of the flight loop's LinkGuard: on LinkLost wait for heartbeats and fly "
        "the step again",
    )
    p.add_argument(
        "--clean-takeoff",
        action="store_true",
        help="no faults until the vehicle is prepared (take-off), then all of them",
    )
    p.add_argument("--gcs-failsafe", choices=("rtl", "land", "hold"), help="the mock's option")
    p.add_argument(
        "--signing",
        action="store_true",
        help="signed link (bridge and mock share a key) and an attacker sending unsigned, "
        "forged and replayed setpoints and commands during the flight",
    )
    p.add_argument("--max-wall-s", type=float, help="stop (partial report) after this long")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    r = soak(a)
    if a.json:
        print(json.dumps(r))
    else:
        for k, v in r.items():
            print(f"{k}: {v}")
    return 0 if r["completed"] else 1


if __name__ == "__main__":
    sys.exit(main())
