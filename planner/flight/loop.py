"""The flight loop: mission + knowledge base -> vehicle -> learner, one cell per setpoint.

``fly(mission, options)`` does, in order: make the log directory and write ``mission.yaml`` (a
copy of the file as read), ``settings.json`` (the resolved mission, the decision-relevant
``FlightConfig``, command-line options, versions) and ``kb_before.npz`` (the knowledge base as
the learner saw it, so ``replay --verify`` can rebuild the same SR table after the flight has
grown the file); start the built-in mock in-process on a free loopback UDP port unless
``--connect`` names a vehicle; connect through the bridge (``flight.tlog`` gets every MAVLink
message in both directions); prepare (take off); run :class:`FlightState` step by step, writing
``decisions.jsonl`` as it goes; finish with the mission's end action; let the flight's best
trajectory join the knowledge base (atomic save, provenance ``flight``); write ``summary.json``.

:func:`run_steps` is the inner loop on its own (used by the benchmark and by tests with a fake
vehicle).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from planner.errors import user_error
from planner.flight.decision_log import DecisionLog
from planner.flight.state import FlightConfig, FlightState, Move, Outcome, make_flight_learner
from planner.mission import Mission

DECISIONS = "decisions.jsonl"
TLOG = "flight.tlog"
SETTINGS = "settings.json"
SUMMARY = "summary.json"
MISSION_COPY = "mission.yaml"
KB_BEFORE = "kb_before.npz"
Q_FINAL = "q_final.npy"  # the learner's Q-table at the end (replay --verify compares it)


@dataclass
class FlyOptions:
    """Command-line choices of ``planner fly`` (all optional)."""

    connect: str | None = None  # vehicle URL; None: the built-in mock
    autopilot: str | None = None  # override the flavour read from the heartbeat
    arm: bool = False  # allowed to arm a real vehicle
    flavour: str | None = None  # the mock's flavour (default truth.flavour)
    mock_mode: str | None = None  # the mock's mode (default truth.mode)
    log_dir: str | None = None
    seed: int | None = None
    steps: int | None = None
    kb: str | None = None
    no_kb: bool = False
    quiet: bool = False
    heartbeat_timeout_s: float = 10.0
    backend: str | None = None  # bridge backend (pymavlink, mavsdk); None: flight.backend
    learner: str | None = None  # override learner.name (e.g. the paper's sarsa_lambda)
    resume: str | None = None  # a log directory: continue that flight (planner fly --resume)
    checkpoint_every_s: float = 0.5  # 0: after every step (finds always checkpoint at once)
    link_give_up_s: float | None = None  # None: max(60 s, 10 x safety.link_timeout_s)
    # MAVLink 2 signing with a real vehicle (--connect): where the key is, never the key
    signing_key_file: str | None = None
    signing_key_env: str | None = None
    stream: IO[str] | None = None  # progress and summary (default stdout)


@dataclass
class FlightResult:
    ok: bool
    summary: dict[str, Any]
    log_dir: Path
    state: FlightState | None = None
    extra: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# Setup


def flight_config(mission: Mission, opts: FlyOptions) -> FlightConfig:
    """The decision-relevant settings of a flight, with command-line overrides applied."""
    if opts.steps is not None and opts.steps < 1:
        raise user_error("command line", "--steps", f"must be >= 1, got {opts.steps}")
    if opts.seed is not None and opts.seed < 0:
        raise user_error("command line", "--seed", f"must be >= 0, got {opts.seed}")
    if opts.learner is not None:
        from planner.learners import EXPLORERS, LEARNERS

        names = (*LEARNERS, *EXPLORERS)
        if opts.learner not in names:
            raise user_error(
                "command line",
                "--learner",
                f"must be one of {', '.join(names)}, got {opts.learner!r}",
            )
    L = mission.learner
    expected = mission.search.expected_patients
    map_hash = ""
    dynamic = True  # a real area: obstacles may move (the explorer lets sensed ones go stale)
    if mission.truth is not None and opts.connect is None:
        from sim.generator import map_hash as _mh

        truth = mission.truth_map()
        map_hash = _mh(truth)
        dynamic = bool(truth.dynamic)
        if expected is None:
            expected = len(truth.patients)
    budget = opts.steps if opts.steps is not None else mission.search.step_budget
    leg = min(mission.search.leg_steps, budget)
    return FlightConfig(
        width=mission.area.width,
        height=mission.area.height,
        cell_m=mission.area.cell_m,
        protocol=mission.search.protocol,
        strategy=mission.search.strategy,
        leg_steps=leg,
        step_budget=budget,
        expected_patients=expected,
        known_obstacles=[int(s) for s in mission.known_map.obstacles],
        learner=opts.learner or L.name,
        learner_settings={
            "alpha": L.alpha,
            "epsilon": L.epsilon,
            "gamma": L.gamma,
            "lam": L.lam,
            "n": L.n,
            "planning_steps": L.planning_steps,
            "traces": L.traces,
            "q_init": L.q_init,
        },
        learner_seed=opts.seed if opts.seed is not None else L.seed,
        use_sr=L.use_sr,
        learner_dynamic=dynamic,
        mission_name=mission.name,
        map_hash=map_hash,
    )


def kb_path_for(mission: Mission, opts: FlyOptions) -> Path | None:
    """``--kb`` (relative to the cwd) beats the mission's path (relative to the mission file)."""
    if opts.no_kb:
        return None
    if opts.kb:
        return Path(opts.kb).expanduser().resolve()
    return mission.kb_path


def load_kb(path: Path | None, width: int, height: int) -> Any:
    from planner.knowledge import KnowledgeBase

    if path is None:
        return None
    return KnowledgeBase.load_or_new(path, width, height)


def build_sr(kb: Any, cfg: FlightConfig) -> Any:
    """The SR table from a knowledge base (None without one, or when it is empty)."""
    if kb is None or not cfg.use_sr or len(kb) == 0:
        return None
    from planner.sr import SRHeuristic

    return SRHeuristic.from_knowledge(kb, cfg.width, cfg.height)


def make_log_dir(log_dir: str | None) -> Path:
    if log_dir:
        p = Path(log_dir)
    else:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        p = Path("flights") / stamp
        k = 1
        while p.exists():
            k += 1
            p = Path("flights") / f"{stamp}-{k}"
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise user_error(
            str(p), "--log-dir", f"cannot create the log directory ({exc.strerror})"
        ) from None
    if (p / DECISIONS).exists():
        raise user_error(str(p), "--log-dir", "already holds a flight; choose another directory")
    return p


def _versions() -> dict[str, str]:
    import numpy
    import pymavlink

    from planner import __version__

    return {
        "quake_planner": __version__,
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
        "pymavlink": getattr(pymavlink, "__version__", "?"),
    }


# ----------------------------------------------------------------------------------------------
# Progress and summary


class Progress:
    """One updating terminal line (a tty only; ``quiet`` or a pipe: nothing until the end)."""

    def __init__(self, stream: IO[str], budget: int, expected: int | None, quiet: bool) -> None:
        self.stream = stream
        self.budget = budget
        self.expected = expected
        self.live = not quiet and hasattr(stream, "isatty") and stream.isatty()
        self.t0 = time.monotonic()
        self.next = 0.0
        self.shown = False

    def update(self, st: FlightState, force: bool = False) -> None:
        if not self.live:
            return
        now = time.monotonic()
        if now < self.next and not force:
            return
        self.next = now + 0.1
        dt = max(now - self.t0, 1e-9)
        exp = "?" if self.expected is None else str(self.expected)
        x, y = st.xy(st.s)
        line = (
            f"step {st.step}/{self.budget}  cell ({x},{y})  {st.phase:<6}  "
            f"found {len(st.found)}/{exp}  {st.step / dt:,.0f} steps/s"
        )
        self.stream.write("\r" + line.ljust(72))
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def format_summary(s: dict[str, Any]) -> str:
    """The end-of-flight summary as a few human lines."""
    exp = s.get("patients_expected")
    found = f"{s['patients_found']}" + (f"/{exp}" if exp is not None else "")
    first = s["steps_to_first_patient"]
    end = f"stopped: {s['stopped']}" if s.get("stopped") else s["end_reason"]
    lines = [
        f"flight {s.get('mission', '')}: {end}",
        f"  patients found   {found}"
        + (f"  ({100 * s['found_fraction']:.0f}%)" if s.get("found_fraction") is not None else ""),
        f"  first patient    {'step ' + str(first) if first >= 0 else 'none'}",
        f"  steps            {s['steps']} ({s['learner_steps']} learner, {s['return_steps']} "
        f"home, {s['bumps']} bumps, {s['setpoints']} setpoints)",
        f"  distance flown   {s['distance_m']:.0f} m",
        f"  time             {s.get('time_s', 0.0):.2f} s  ({s.get('steps_per_s', 0.0):,.0f} "
        f"steps/s)",
        f"  return           env {s['env_return']:g}, shaped {s['shaped_return']:.3f}",
    ]
    ln = s.get("link")
    if ln and (ln.get("losses") or ln.get("resumes") or ln.get("setpoint_retries")):
        acts = ", ".join(
            f"{a['action']} at step {a['step']}" for a in ln.get("failsafe_actions", [])[:4]
        )
        lines.append(
            f"  link             {ln['losses']} losses, {ln['time_without_link_s']:.1f} s "
            f"without link, {ln.get('setpoint_retries', 0)} setpoint resends, "
            f"{ln.get('resumes', 0)} resumes" + (f"; failsafe: {acts}" if acts else "")
        )
    tk = s.get("takeover")
    if tk and tk.get("takeovers"):
        lines.append(
            f"  takeovers        {tk['takeovers']} (vehicle left the setpoint mode), "
            f"{tk.get('handed_back', 0)} handed back, {tk.get('paused_s', 0.0):.1f} s paused"
        )
    if ln and ln.get("signing"):
        sg = ln["signing"]
        lines.append(
            f"  signing          {sg.get('good', 0)} good, {sg.get('bad', 0)} bad signatures, "
            f"{sg.get('rejected', 0)} rejected"
        )
    mk = s.get("mock")
    if mk:
        lost = mk.get("fault_tx_lost", 0) + mk.get("fault_rx_lost", 0)
        lines.append(
            f"  mock             {mk.get('failsafes', 0)} failsafes, "
            f"{mk.get('battery_failsafes', 0)} battery, {mk.get('gcs_failsafes', 0)} GCS-loss; "
            f"{lost} datagrams lost, {mk.get('sig_bad', 0) + mk.get('sig_unsigned', 0)} "
            f"rejected signatures"
        )
    if s.get("kb"):
        kb = s["kb"]
        lines.append(
            f"  knowledge base   {kb['path']}: {kb['before']} -> {kb['after']} trajectories"
        )
    if s.get("log_dir"):
        lines.append(f"  logs             {s['log_dir']}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# The loop


def run_steps(
    state: FlightState,
    vehicle: Any,
    log: DecisionLog | None = None,
    progress: Progress | None = None,
    t0: float | None = None,
    *,
    guard: Any = None,
    checkpointer: Any = None,
    first: Move | None = None,
    takeover: Any = None,
) -> None:
    """Step until the flight is over: decide, fly (or bump without traffic), learn, log.

    ``guard`` (:class:`planner.flight.linkloss.LinkGuard`): link-loss watch; without it a
    ``LinkLost`` ends the flight. ``checkpointer``: writes the state after steps
    (:class:`planner.flight.checkpoint.Checkpointer`). ``first``: a move already decided (a
    resumed flight's step in flight), sent before asking the state for the next one.
    ``takeover`` (:class:`planner.flight.takeover.TakeoverWatch`): pauses the flight while a
    pilot or the autopilot's own failsafe has the vehicle; without it ``ModeChanged`` ends the
    flight. The loop returns early (the state not done) when ``takeover.ended`` is set."""
    from bridge.errors import LinkLost, ModeChanged

    t0 = time.monotonic() if t0 is None else t0
    pending = first
    while True:
        mv = pending if pending is not None else state.next_move()
        pending = None
        if mv is None:
            break
        if state.cleared or state.marked:
            forget_marks(state, vehicle)
        rec = None
        try:
            mode = None if takeover is None else takeover.left()
            if mode is not None:
                # out of the setpoint mode between steps (seen while bumping, or after a
                # step): nothing more is sent until it is handed back
                rec = _pause(state, vehicle, mv, log, guard, takeover, mode, "between_steps")
                if rec is None:
                    if takeover.ended is not None:
                        break
                    pending = mv
                    continue
            elif state.must_bump(mv):
                # no traffic, but the link is still watched (pumped) while the learner bumps
                if guard is not None and guard.due() and not guard.healthy():
                    rec = _recover(state, vehicle, mv, log, guard, "heartbeat_idle")
                if rec is None:
                    rec = state.apply(mv, state.bump_outcome())
            else:
                if guard is not None and not guard.healthy():
                    rec = _recover(state, vehicle, mv, log, guard, "heartbeat")
                if rec is None:
                    try:
                        out = Outcome.from_vehicle(vehicle.goto_cell(*mv.target))
                    except LinkLost:
                        if guard is None:
                            raise
                        rec = _recover(state, vehicle, mv, log, guard, "lost_in_step")
                        if rec is None:
                            pending = mv  # it never happened: the same decision goes out again
                            continue
                    else:
                        rec = state.apply(mv, out)
        except ModeChanged as exc:
            # the bridge raised before (or instead of) completing the step: not counted here
            if takeover is None:
                raise
            rec = _pause(state, vehicle, mv, log, guard, takeover, exc.mode, "in_step")
            if rec is None:
                if takeover.ended is not None:
                    break
                pending = mv
                continue
        if log is not None:
            rec["t"] = round(time.monotonic() - t0, 6)
            log.write(rec)
        if checkpointer is not None:
            checkpointer.after_step(state, bool(rec["found"]))
        if progress is not None:
            progress.update(state)


def _pause(
    state: FlightState,
    vehicle: Any,
    mv: Move,
    log: Any,
    guard: Any,
    takeover: Any,
    mode: str,
    why: str,
) -> dict[str, Any] | None:
    """A takeover: wait for the hand-back, then settle ``mv`` (record, or None: send it again).
    A link lost while the vehicle is being retaken is ridden out as any other."""
    from bridge.errors import LinkLost

    try:
        return takeover.pause(state, mv, mode, why)  # type: ignore[no-any-return]
    except LinkLost:
        if guard is None:
            raise
        return _recover(state, vehicle, mv, log, guard, "lost_in_takeover")


def forget_marks(state: FlightState, vehicle: Any) -> None:
    """The state forgot stale marks (``state.cleared``) or marked a cell that never let the
    vehicle in (``state.marked``): so does the vehicle's gate, else the re-test is refused
    without traffic, or the next outcome's neighbours clear the mark again."""
    sb = getattr(vehicle, "sensed_blocked", None)
    if isinstance(sb, set):
        for c in state.cleared:
            sb.discard(state.xy(c))
        for c in state.marked:
            sb.add(state.xy(c))
    state.cleared = []
    state.marked = []


def _recover(
    state: FlightState, vehicle: Any, mv: Move, log: Any, guard: Any, why: str
) -> dict[str, Any] | None:
    """Ride out a lost link, then settle the step in flight (applied: its record; else None).
    A link that drops again while the vehicle is being taken back starts the wait again."""
    from bridge.errors import LinkLost
    from planner.flight.linkloss import LinkGaveUp, listen, resolve

    while True:
        try:
            guard.ride_out(state.step, why)
            # the detector's 2 Hz repeat: a patient under the vehicle is only heard that way
            # after a reconnect (the mock's re-sent arrival leaves the detector out)
            listen(vehicle)
            return resolve(state, vehicle, mv, log, guard, why="link")
        except LinkGaveUp:
            raise
        except LinkLost:
            why = "lost_again"


def vehicle_cell(vehicle: Any) -> tuple[int, int]:
    """The vehicle's current cell from ``vehicle.sense()``."""
    return vehicle_senses(vehicle)[0]


def vehicle_senses(vehicle: Any) -> tuple[tuple[int, int], list[bool] | None]:
    """``(cell, neighbours_blocked)`` from ``vehicle.sense()``."""
    sensed = vehicle.sense()
    cell = getattr(sensed, "cell", None)
    nb = getattr(sensed, "neighbours_blocked", None)
    if cell is None and isinstance(sensed, dict):
        cell, nb = sensed.get("cell"), sensed.get("neighbours_blocked")
    if cell is None:
        cell = sensed[0]
    return (int(cell[0]), int(cell[1])), (None if nb is None else [bool(b) for b in nb])


def fly(mission: Mission, opts: FlyOptions | None = None) -> FlightResult:
    """Fly ``mission`` (see the module docstring). Raises UserError/BridgeError for problems a
    user must fix; always ends the vehicle's flight with the end action once it has taken off."""
    opts = opts or FlyOptions()
    if opts.resume:
        return resume(opts)
    if opts.connect is None and mission.truth is None:
        raise user_error(
            mission.source,
            "truth",
            "is needed to fly the built-in mock (or give --connect URL for a real vehicle)",
        )
    if opts.connect is not None:
        for flag, v in (("--flavour", opts.flavour), ("--mock-mode", opts.mock_mode)):
            if v is not None:
                raise user_error(
                    "command line",
                    flag,
                    "is for the built-in mock; with "
                    "--connect the vehicle's heartbeat (or --autopilot) decides",
                )
    _check_checkpoint_option(opts)
    cfg = flight_config(mission, opts)
    kb_path = kb_path_for(mission, opts)
    kb = load_kb(kb_path, cfg.width, cfg.height)
    log_dir = make_log_dir(opts.log_dir)
    kb_before = len(kb) if kb is not None else None
    if kb is not None:
        kb.save(log_dir / KB_BEFORE)
    (log_dir / MISSION_COPY).write_text(mission.text or "", encoding="utf-8")
    copy_mission_files(mission, log_dir)
    use_mock = opts.connect is None
    flavour = opts.flavour or (mission.truth.flavour if mission.truth else None)
    settings = {
        "flight": cfg.to_dict(),
        "mission": mission.to_dict(),
        "mission_file": str(Path(mission.source).resolve()),
        "options": {k: v for k, v in vars(opts).items() if k != "stream"},
        "knowledge_base": str(kb_path) if kb_path else None,
        "kb_before": KB_BEFORE if kb is not None else None,
        "vehicle": "mock" if use_mock else opts.connect,
        "flavour": flavour if use_mock else opts.autopilot,
        "versions": _versions(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    _write_json(log_dir / SETTINGS, settings)
    sr = build_sr(kb, cfg)
    warm_up(cfg, sr)
    state = FlightState(cfg, make_flight_learner(cfg, sr))
    session = _Session(mission, cfg, state, log_dir, opts, settings)
    session.kb_path, session.kb, session.kb_before = kb_path, kb, kb_before
    return session.run(use_mock=use_mock, flavour=flavour, url=opts.connect)


def warm_up(cfg: FlightConfig, sr: Any) -> None:
    """Compile the learner's kernels before take-off, on a throwaway learner (its own random
    stream copy; the flight's learner is untouched). On a cold JIT cache the first decisions
    would otherwise stall the loop for seconds in the air, long enough for the bridge's
    watchdog to stop the PX4 setpoint stream and the vehicle to fall back to HOLD."""
    learner = make_flight_learner(cfg, sr)
    known = {int(c) for c in cfg.known_obstacles}  # state indices
    s0 = next(s for s in range(cfg.n_states) if s not in known)
    nb = [False, False, False, False]
    if hasattr(learner, "sense"):
        learner.sense(s0, nb)
    learner.start(s0)
    if hasattr(learner, "sense"):
        learner.observe(0.0, s0, False, blocked=nb)
    else:
        learner.observe(0.0, s0, False)


def _check_checkpoint_option(opts: FlyOptions) -> None:
    e = opts.checkpoint_every_s
    if not (isinstance(e, int | float) and e >= 0 and e == e):
        raise user_error("command line", "--checkpoint-every", f"must be >= 0 seconds, got {e}")


class _Session:
    """One run of the planner process over a flight: a new flight, or a resumed one."""

    def __init__(
        self,
        mission: Mission,
        cfg: FlightConfig,
        state: FlightState,
        log_dir: Path,
        opts: FlyOptions,
        settings: dict[str, Any],
    ) -> None:
        self.mission, self.cfg, self.state, self.log_dir = mission, cfg, state, log_dir
        self.opts, self.settings = opts, settings
        self.out = opts.stream or sys.stdout
        self.kb_path: Path | None = None
        self.kb: Any = None
        self.kb_before: int | None = None
        self.resuming = False
        self.resume_info: dict[str, Any] = {}
        self.loop_before: dict[str, Any] = {}  # counters of earlier runs (checkpoint)
        self.t_last = 0.0  # the decision log's last "t" (a resumed flight's clock goes on)

    def run(self, use_mock: bool, flavour: str | None, url: str | None) -> FlightResult:
        from planner.flight import connect as _c
        from planner.flight.checkpoint import CHECKPOINT, Checkpointer
        from planner.flight.linkloss import LinkGuard
        from planner.flight.takeover import TakeoverWatch

        mission, cfg, state, opts, log_dir = (
            self.mission,
            self.cfg,
            self.state,
            self.opts,
            self.log_dir,
        )
        out = self.out
        mock = None
        vehicle = None
        log: DecisionLog | None = None  # created at take-off: a failed connect leaves no flight
        progress = Progress(out, cfg.step_budget, cfg.expected_patients, opts.quiet)
        t_start = time.monotonic()
        summary: dict[str, Any] = {}
        prepared = False
        guard: Any = None
        ckpt: Any = None
        takeover: Any = None
        try:
            if use_mock:
                mock, url = _c.start_mock(mission, flavour=flavour, mode=opts.mock_mode)
            assert url is not None
            # a resumed flight's telemetry log goes on (appended, closed with the vehicle)
            vehicle = _c.connect(
                mission,
                url,
                tlog=log_dir / TLOG,
                mock=use_mock,
                opts=opts,
                tlog_append=self.resuming,
            )
            if self.resuming:
                _restore_vehicle(vehicle, state)
            vehicle.prepare(mission.flight.altitude_m)
            prepared = True
            (x0, y0), nb0 = vehicle_senses(vehicle)
            if not state.in_grid(x0, y0):
                raise user_error(
                    mission.source,
                    "area",
                    f"the vehicle is at cell ({x0}, {y0}), "
                    f"outside the {cfg.width}x{cfg.height} search grid",
                )
            log = DecisionLog(log_dir / DECISIONS)
            guard = LinkGuard(
                vehicle,
                mission.safety.link_loss_action,
                mission.flight.altitude_m,
                mission.safety.link_timeout_s,
                give_up_s=opts.link_give_up_s,
                log=log,
            )
            guard.absorb(self.loop_before.get("link"))

            def say(line: str) -> None:
                # the operator must see this even with --quiet (a live line is ended first)
                if progress.shown:
                    out.write("\n")
                out.write(line + "\n")
                out.flush()

            takeover = TakeoverWatch(
                vehicle,
                mission.safety.takeover_wait_s,
                mission.flight.altitude_m,
                log=log,
                say=say,
            )
            takeover.absorb(self.loop_before.get("takeover"))
            ckpt = Checkpointer(
                log_dir / CHECKPOINT,
                every_s=opts.checkpoint_every_s,
                extra=lambda: {
                    "link": guard.stats(),
                    "takeover": takeover.stats(),
                    "t": time.monotonic() - t0,
                },
            )
            first: Move | None = None
            if not self.resuming:
                log.header(
                    cfg.to_dict(),
                    [x0, y0],
                    mission=mission.name,
                    vehicle=self.settings["vehicle"],
                    start_neighbours=nb0,
                )
                t0 = time.monotonic()
                state.begin(state.state_of(x0, y0), nb0)
            else:
                t0 = time.monotonic() - self.t_last
                guard.resumes += 1
                log.write(
                    {
                        "type": "resume",
                        "after_step": state.step,
                        "vehicle_cell": [x0, y0],
                        "t": round(self.t_last, 6),
                        **self.resume_info,
                    }
                )
                first = self._settle_step_in_flight(vehicle, log, guard, t0)
            try:
                ckpt.write(state)
                # the dwell is the bridge's settle time (connect.bridge_settings), not slept here
                run_steps(
                    state,
                    vehicle,
                    log,
                    progress,
                    t0,
                    guard=guard,
                    checkpointer=ckpt,
                    first=first,
                    takeover=takeover,
                )
                ckpt.write(state)  # also after a takeover ended it: --resume goes on from here
            except KeyboardInterrupt:
                state.end_reason = "interrupted"
                raise
            finally:
                if state.step:
                    progress.update(state, force=True)  # the final count, not the last 0.1 s tick
                progress.close()
                elapsed = time.monotonic() - t0
                summary = state.summary()
                summary.update(
                    mission=mission.name,
                    time_s=elapsed,
                    steps_per_s=state.step / elapsed if elapsed > 0 else 0.0,
                    log_dir=str(log_dir),
                    link=guard.stats(),
                    takeover=takeover.stats(),
                    checkpoint=ckpt.stats(),
                )
                if takeover.ended is not None:
                    # the vehicle ended it (a pilot kept it, or it landed): not the search
                    summary["end_reason"] = "mode_changed"
                    summary["stopped"] = f"mode_changed ({takeover.ended['mode']})"
                if mock is not None:
                    # the built-in mock's own view: signature checks, faults, failsafes
                    summary["mock"] = mock.counters.as_dict()
                if not state.end_reason and takeover is not None and takeover.ended is None:
                    summary["end_reason"] = "error"
                elif not state.end_reason and takeover is None:
                    summary["end_reason"] = "error"
            if takeover.ended is None:
                vehicle.finish(mission.safety.end_action)
            # else no end action: the pilot (or the autopilot's failsafe) has the vehicle
            prepared = False
        finally:
            if prepared and vehicle is not None and (takeover is None or takeover.ended is None):
                try:  # a crash or Ctrl-C in the loop: still bring the vehicle home
                    vehicle.finish(mission.safety.end_action)
                except Exception:  # noqa: BLE001 - the original error matters more
                    pass
            if vehicle is not None:
                vehicle.close()
            if mock is not None:
                mock.stop()
            if log is not None:
                if summary:
                    log.write({"type": "summary", **summary})
                log.close()
        summary["setup_s"] = time.monotonic() - t_start - summary.get("time_s", 0.0)
        import numpy as np

        np.save(log_dir / Q_FINAL, state.learner.q)
        summary["kb"] = _join_kb(state, cfg, self.kb_path, self.kb, self.kb_before, mission)
        _write_json(log_dir / SUMMARY, summary)
        out.write(format_summary(summary) + "\n")
        out.flush()
        # a flight the vehicle ended (takeover not handed back) is not a success: exit 1
        ok = takeover is None or takeover.ended is None
        return FlightResult(ok=ok, summary=summary, log_dir=log_dir, state=state)

    def _settle_step_in_flight(
        self, vehicle: Any, log: DecisionLog, guard: Any, t0: float
    ) -> Move | None:
        """The planner died between a setpoint and its logged outcome: settle that step once
        (applied from where the vehicle is, or sent again). Returns the move to send first."""
        from planner.flight.linkloss import listen, resolve

        state = self.state
        mv = state.next_move()
        if mv is None:
            return None
        listen(vehicle)  # the detector's 2 Hz repeat, if the vehicle sits on a patient
        rec = resolve(state, vehicle, mv, log, guard, why="resume")
        if rec is None:
            return mv
        rec["t"] = round(time.monotonic() - t0, 6)
        log.write(rec)
        return None


# ----------------------------------------------------------------------------------------------
# Resume (issue 5: crash recovery)


def _restore_vehicle(vehicle: Any, state: FlightState) -> None:
    """A new bridge connection knows nothing of the flight so far: give it the obstacles the
    flight has sensed (its gate and ``neighbours_blocked`` use them) and the finds (a patient
    has one cell: its repeats are not taken for a find next door)."""
    import numpy as np

    cells = {state.xy(int(c)) for c in np.flatnonzero(state.sensed)}
    dets = [
        ((int(f["cell"][0]), int(f["cell"][1])), int(p)) for f in state.finds for p in f["patients"]
    ]
    vehicle.restore(sensed_blocked=cells, detections=dets)


def _trim_torn_tail(path: Path) -> int:
    """Cut a decision log after its last complete line (a kill mid-write) so appending keeps
    every line whole; returns the bytes cut."""
    data = path.read_bytes()
    keep = data.rfind(b"\n") + 1
    if keep < len(data):
        with open(path, "r+b") as f:
            f.truncate(keep)
    return len(data) - keep


def _trim_tlog(path: Path) -> dict[str, Any]:
    """Cut a telemetry log at its first damaged record (a kill mid-write), so records
    appended after the restart stay readable by our reader and by mavlogdump.py."""
    from bridge.tlog import read_tlog

    if not path.exists():
        return {"records": 0, "cut_bytes": 0}
    reader = read_tlog(path)
    n = sum(1 for _ in reader)
    cut = 0
    if reader.error_offset is not None:
        size = path.stat().st_size
        cut = size - int(reader.error_offset)
        with open(path, "r+b") as f:
            f.truncate(int(reader.error_offset))
    return {"records": n, "cut_bytes": cut}


def resume(opts: FlyOptions) -> FlightResult:
    """``planner fly --resume LOG_DIR``: continue a flight whose planner died.

    The state comes from ``checkpoint.qpck`` (or from the take-off, without one) plus every
    step the decision log holds after it, re-applied with their logged outcomes (the decisions
    are checked against the log on the way); the vehicle is the one the flight flew (the URL
    in ``settings.json``, or ``--connect``); the decision log and ``flight.tlog`` are appended
    to. At most the step in flight is lost, and it is settled once (see
    :func:`planner.flight.linkloss.resolve`)."""
    from planner.flight.checkpoint import CHECKPOINT, load
    from planner.flight.decision_log import read_decision_log
    from planner.mission import parse_mission

    log_dir = Path(opts.resume or "")
    src = str(log_dir)
    if not (log_dir / DECISIONS).exists():
        raise user_error(src, "--resume", f"no {DECISIONS}: not a flight log directory")
    try:
        settings = json.loads((log_dir / SETTINGS).read_text(encoding="utf-8"))
        cfg = FlightConfig.from_dict(settings["flight"])
    except FileNotFoundError:
        raise user_error(str(log_dir / SETTINGS), "file", "missing: cannot resume") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise user_error(str(log_dir / SETTINGS), "file", f"unreadable ({exc})") from None
    mfile = log_dir / MISSION_COPY
    base = Path(settings.get("mission_file") or mfile).parent
    if not base.exists():
        base = log_dir
    mission = parse_mission(mfile.read_text(encoding="utf-8"), str(mfile), base_dir=base)
    url = opts.connect or settings.get("vehicle")
    if not url or url == "mock":
        raise user_error(
            src,
            "--resume",
            "this flight flew the built-in mock inside the planner process, which died with "
            "it; give --connect URL of the still-flying vehicle",
        )
    _trim_torn_tail(log_dir / DECISIONS)
    header = None
    steps: list[dict[str, Any]] = []
    for rec in read_decision_log(log_dir / DECISIONS):
        if rec["type"] == "header":
            header = rec
        elif rec["type"] == "step":
            steps.append(rec)
    if header is None:
        raise user_error(
            str(log_dir / DECISIONS), "--resume", "no header: the flight never took off"
        )
    for i, r in enumerate(steps):
        if r["step"] != i + 1:
            raise user_error(
                str(log_dir / DECISIONS),
                f"step {r['step']}",
                f"out of order (expected step {i + 1})",
            )
    kb = None
    if settings.get("kb_before"):
        from planner.knowledge import KnowledgeBase

        kb = KnowledgeBase.load(log_dir / settings["kb_before"], cfg.width, cfg.height)
    sr = build_sr(kb, cfg)
    warm_up(cfg, sr)
    state = FlightState(cfg, make_flight_learner(cfg, sr))
    loop_before: dict[str, Any] = {}
    ck = log_dir / CHECKPOINT
    from_step = 0
    if ck.exists():
        _hdr, snap = load(ck)
        try:
            state.restore(snap["state"])
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise user_error(str(ck), "checkpoint", f"does not fit this flight ({exc})") from None
        loop_before = snap.get("loop") or {}
        from_step = state.step
        if from_step > len(steps):
            raise user_error(
                str(ck),
                "checkpoint",
                f"is at step {from_step} but {DECISIONS} ends at step {len(steps)}",
            )
    else:
        x0, y0 = header["start_cell"]
        state.begin(state.state_of(x0, y0), header.get("start_neighbours"))
    for r in steps[from_step:]:  # what the log knows beyond the checkpoint
        mv = state.next_move()
        want = (r["phase"], r["action"], list(r["target"]))
        if mv is None or (mv.phase, mv.action, list(mv.target)) != want:
            raise user_error(
                str(log_dir / DECISIONS),
                f"step {r['step']}",
                "does not follow from the checkpoint (a log of another flight?)",
            )
        state.apply(mv, Outcome.from_dict(r["outcome"]))
    if state.done:
        raise user_error(src, "--resume", f"this flight is over ({state.end_reason})")
    tl = _trim_tlog(log_dir / TLOG)
    resumes = list(settings.get("resumes", []))
    resumes.append(
        {
            "at": datetime.now(UTC).isoformat(timespec="seconds"),
            "after_step": state.step,
            "from_checkpoint_step": from_step,
            "vehicle": url,
        }
    )
    settings["resumes"] = resumes
    _write_json(log_dir / SETTINGS, settings)
    o = settings.get("options") or {}
    merged = FlyOptions(
        connect=url,
        autopilot=opts.autopilot or o.get("autopilot"),
        arm=opts.arm or bool(o.get("arm")),
        backend=opts.backend or o.get("backend"),
        log_dir=str(log_dir),
        quiet=opts.quiet,
        heartbeat_timeout_s=opts.heartbeat_timeout_s,
        checkpoint_every_s=opts.checkpoint_every_s,
        link_give_up_s=opts.link_give_up_s,
        signing_key_file=opts.signing_key_file or o.get("signing_key_file"),
        signing_key_env=opts.signing_key_env or o.get("signing_key_env"),
        stream=opts.stream,
    )
    session = _Session(mission, cfg, state, log_dir, merged, settings)
    session.resuming = True
    session.loop_before = loop_before
    session.t_last = float(steps[-1].get("t", 0.0)) if steps else 0.0
    session.resume_info = {
        "from_checkpoint_step": from_step,
        "replayed_from_log": len(steps) - from_step,
        "tlog": tl,
    }
    kb_path = settings.get("knowledge_base")
    session.kb_path = Path(kb_path) if kb_path else None
    session.kb, session.kb_before = kb, (len(kb) if kb is not None else None)
    return session.run(use_mock=False, flavour=None, url=url)


def _join_kb(
    state: FlightState,
    cfg: FlightConfig,
    kb_path: Path | None,
    kb: Any,
    before: int | None,
    mission: Mission,
) -> dict[str, Any] | None:
    """The flight's best trajectory joins the knowledge base (re-read first, so a concurrent
    writer's additions are kept; saved atomically)."""
    if kb_path is None or kb is None:
        return None
    info: dict[str, Any] = {"path": str(kb_path), "before": before, "after": before, "added": 0}
    protocol = cfg.protocol
    if hasattr(state.learner, "trajectory"):
        # the explorer writes its D* entry itself: shortest known paths base -> each find
        from planner.flight.state import found_cells

        cells = found_cells(state)
        s, a, s2 = state.learner.trajectory(state.start, cells)
        best = (2.0 * len(cells), s, a, s2) if cells else None
        protocol = "paper"
    else:
        best = state.best_trajectory()
    if not mission.knowledge_base.update or best is None or best[0] <= 0:
        # a segment that found nobody teaches nothing worth imitating
        return info
    from planner.knowledge import KnowledgeBase, Trajectory

    ret, s, a, s2 = best
    traj = Trajectory(
        states=s,
        actions=a,
        next_states=s2,
        env_return=ret,
        source="flight",
        env_id=-1,
        seed=cfg.learner_seed,
        map_hash=cfg.map_hash,
        learner=cfg.learner,
        protocol=protocol,
        episode=-1,
    )
    fresh = KnowledgeBase.load_or_new(kb_path, cfg.width, cfg.height)
    fresh.add(traj)
    kb_path.parent.mkdir(parents=True, exist_ok=True)
    fresh.save(kb_path)
    info.update(after=len(fresh), added=1, length=int(len(s)), env_return=ret)
    return info


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def copy_mission_files(mission: Mission, log_dir: Path) -> None:
    """Also keep a picture file the truth was read from (the copy of the YAML names it)."""
    if mission.truth is not None and mission.truth.file:
        shutil.copy2(mission.truth.file, log_dir / Path(mission.truth.file).name)
