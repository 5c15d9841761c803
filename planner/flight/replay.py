"""Replay of a recorded flight: summary, PNG map, telemetry re-stream, decision verification.

A flight's log directory (see :mod:`planner.flight.loop`) holds ``decisions.jsonl``,
``flight.tlog``, ``settings.json``, ``summary.json``, ``mission.yaml`` and ``kb_before.npz``. A
bare ``.tlog`` (from us or any ground station) is also accepted: its summary and map come from
the telemetry alone.

- :func:`summarize` / :func:`format_report`: what happened (steps, finds, distance, messages).
- :func:`render_png`: the map: obstacles known before the flight, obstacles met (sensed), the
  path flown, the start, the finds and the setpoints sent (from the tlog, in grid coordinates).
- :func:`restream`: vehicle-to-ground messages of the tlog, re-sent to a URL at the recorded pace
  times ``speed`` (2 = twice as fast; 0 = as fast as possible), as the same raw packets (same
  system ids and sequence numbers), so a ground station sees the flight again.
- :func:`verify`: re-runs the planner (same learner, seed, settings and knowledge base as
  recorded) on the recorded observations and reports ``identical`` or the first step whose
  decision (phase, action, target, or the Q values behind it) differs.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from planner.errors import user_error
from planner.flight.decision_log import read_decision_log
from planner.flight.loop import DECISIONS, KB_BEFORE, Q_FINAL, SETTINGS, SUMMARY, TLOG
from planner.flight.state import FlightConfig, FlightState, Outcome, make_flight_learner

ACTIONS = ("up", "down", "left", "right")


@dataclass
class FlightLog:
    """A recorded flight as read from disk."""

    path: Path  # the log directory (or the tlog's directory)
    tlog: Path | None
    settings: dict[str, Any] = field(default_factory=dict)
    header: dict[str, Any] | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)  # link losses, resumes

    @property
    def config(self) -> FlightConfig | None:
        d = self.settings.get("flight") or (self.header or {}).get("settings")
        return FlightConfig.from_dict(d) if d else None


def load_flight(path: str | Path) -> FlightLog:
    """A log directory, its ``decisions.jsonl``, or a ``.tlog`` file."""
    p = Path(path)
    if not p.exists():
        raise user_error(str(p), "log", "no such flight log directory or .tlog file")
    if p.is_file() and p.suffix == ".jsonl":
        p = p.parent
    if p.is_file():
        if p.suffix != ".tlog":
            raise user_error(str(p), "log", "expected a flight log directory or a .tlog file")
        # a tlog inside a flight directory gets the decisions too, if they are there
        if p.name == TLOG and (p.parent / DECISIONS).exists():
            return _load_dir(p.parent)
        return FlightLog(path=p.parent, tlog=p)
    return _load_dir(p)


def _load_dir(d: Path) -> FlightLog:
    if not (d / DECISIONS).exists():
        tlogs = sorted(d.glob("*.tlog"))
        if tlogs:
            return FlightLog(path=d, tlog=tlogs[0])
        raise user_error(str(d), "log", f"no {DECISIONS} or .tlog in this directory")
    fl = FlightLog(path=d, tlog=(d / TLOG) if (d / TLOG).exists() else None)
    if (d / SETTINGS).exists():
        try:
            fl.settings = json.loads((d / SETTINGS).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise user_error(str(d / SETTINGS), "file", f"unreadable ({exc})") from None
    for rec in read_decision_log(d / DECISIONS):
        t = rec.get("type")
        if t == "header":
            fl.header = rec
        elif t == "step":
            fl.steps.append(rec)
        elif t == "summary":
            fl.summary = rec
        elif t in ("link_lost", "link_back", "reposition", "rebase", "resume"):
            fl.events.append(rec)  # issue 5: not steps, never re-run by --verify
    if fl.summary is None and (d / SUMMARY).exists():
        try:
            fl.summary = json.loads((d / SUMMARY).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            fl.summary = None
    return fl


# ----------------------------------------------------------------------------------------------
# Summary


def tlog_stats(tlog: Path) -> dict[str, Any]:
    """Counts and timing of a ``.tlog`` (plus where a damaged tail stopped the reader)."""
    from bridge.tlog import IN, read_tlog

    reader = read_tlog(tlog)
    counts: dict[str, int] = {}
    n_in = n_out = 0
    t_first = t_last = None
    track: list[tuple[float, float]] = []
    setpoints: list[tuple[float, float]] = []
    for rec in reader:
        name = rec.msg.get_type()
        counts[name] = counts.get(name, 0) + 1
        if rec.direction == IN:
            n_in += 1
            if name == "LOCAL_POSITION_NED":
                track.append((rec.msg.x, rec.msg.y))
        else:
            n_out += 1
            if name == "SET_POSITION_TARGET_LOCAL_NED":
                setpoints.append((rec.msg.x, rec.msg.y))
        t_first = rec.timestamp if t_first is None else t_first
        t_last = rec.timestamp
    return {
        "records": n_in + n_out,
        "from_vehicle": n_in,
        "to_vehicle": n_out,
        "duration_s": (t_last - t_first) if t_first is not None else 0.0,
        "messages": dict(sorted(counts.items(), key=lambda kv: -kv[1])),
        "error": reader.error,
        "track_ned": track,
        "setpoints_ned": setpoints,
    }


def summarize(fl: FlightLog) -> dict[str, Any]:
    """A replay summary: the flight's own summary (or one rebuilt from the steps) + the tlog's."""
    out: dict[str, Any] = {"log": str(fl.path)}
    if fl.steps or fl.header:
        found: dict[str, int] = {}
        for r in fl.steps:
            for p in r.get("found", []):
                found.setdefault(str(p), r["step"])
        cfg = fl.config
        out.update(
            mission=(fl.header or {}).get("mission", ""),
            steps=len(fl.steps),
            learner_steps=sum(r["phase"] == "search" for r in fl.steps),
            return_steps=sum(r["phase"] == "return" for r in fl.steps),
            bumps=sum(not r["outcome"]["moved"] for r in fl.steps),
            setpoints=sum(bool(r["outcome"].get("sent", True)) for r in fl.steps),
            patients_found=len(found),
            patients_expected=cfg.expected_patients if cfg else None,
            steps_to_first_patient=min(found.values()) if found else -1,
            found=found,
            env_return=sum(r["reward"] for r in fl.steps),
            distance_m=sum(r["outcome"]["moved"] for r in fl.steps) * (cfg.cell_m if cfg else 1),
            end_reason=(fl.summary or {}).get("end_reason", "log ends (flight interrupted?)"),
            time_s=fl.steps[-1].get("t", 0.0) if fl.steps else 0.0,
            link_losses=sum(e["type"] == "link_lost" for e in fl.events),
            resumes=sum(e["type"] == "resume" for e in fl.events),
        )
    if fl.tlog is not None and fl.tlog.exists():
        st = tlog_stats(fl.tlog)
        out["tlog"] = {k: v for k, v in st.items() if k not in ("track_ned", "setpoints_ned")}
    return out


def format_report(s: dict[str, Any]) -> str:
    lines = [f"flight log {s['log']}"]
    if "steps" in s:
        exp = s.get("patients_expected")
        found = f"{s['patients_found']}" + (f"/{exp}" if exp is not None else "")
        if s["found"]:
            found += f"  at steps {', '.join(str(v) for v in s['found'].values())}"
        first = s["steps_to_first_patient"]
        lines += [
            f"  mission          {s.get('mission', '')}  ({s['end_reason']})",
            f"  patients found   {found}",
            f"  first patient    {f'step {first}' if first >= 0 else 'none'}",
            f"  steps            {s['steps']} ({s['learner_steps']} learner, {s['return_steps']} "
            f"home, {s['bumps']} bumps, {s['setpoints']} setpoints)",
            f"  distance flown   {s['distance_m']:.0f} m in {s['time_s']:.2f} s",
            f"  env return       {s['env_return']:g}",
        ]
        if s.get("link_losses") or s.get("resumes"):
            lines.append(
                f"  interruptions    {s['link_losses']} link losses, {s['resumes']} resumes "
                "(planner restarts)"
            )
    if "tlog" in s:
        t = s["tlog"]
        top = ", ".join(f"{k} {v}" for k, v in list(t["messages"].items())[:6])
        lines += [
            f"  telemetry        {t['records']} messages ({t['from_vehicle']} from the vehicle, "
            f"{t['to_vehicle']} to it) over {t['duration_s']:.2f} s",
            f"  most frequent    {top}",
        ]
        if t["error"]:
            lines.append(f"  tlog damaged     {t['error']}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# PNG map


def render_png(fl: FlightLog, out: str | Path) -> Path:
    """Draw the flight (matplotlib, Agg backend) and write a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import ListedColormap

    out = Path(out)
    cfg = fl.config
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    geo = _geo_from_settings(fl.settings)
    if cfg is not None:
        w, h = cfg.width, cfg.height
        # each cell as last observed (moving obstacles come and go): 0 never seen, 1 visited,
        # 2 blocked when last sensed, 3 known before the flight, 4 met once but free later
        last = np.full((h, w), -1, dtype=np.int64)  # -1 unknown, 0 free, 1 blocked
        ever = np.zeros((h, w), dtype=bool)
        visited = np.zeros((h, w), dtype=bool)

        def seen(x: int, y: int, blocked: bool) -> None:
            if 0 <= x < w and 0 <= y < h:
                last[y, x] = int(blocked)
                ever[y, x] |= blocked

        for r in fl.steps:
            o = r["outcome"]
            x, y = o["cell"]
            visited[y, x] = True
            seen(x, y, False)
            for a, b in enumerate((o.get("neighbours_blocked") or [])[:4]):
                seen(x + (0, 0, -1, 1)[a], y + (1, -1, 0, 0)[a], bool(b))
            if o["blocked"] and not o["moved"] and o.get("sent", True):
                seen(r["target"][0], r["target"][1], True)
        grid = np.where(visited, 1, 0)
        grid[ever & (last == 0)] = 4
        grid[last == 1] = 2
        for s in cfg.known_obstacles:
            grid[s // w, s % w] = 3
        cmap = ListedColormap(["#f4f4f4", "#cfe3f5", "#404040", "#8a6d3b", "#a9a9a9"])
        ax.imshow(
            grid,
            origin="lower",
            cmap=cmap,
            vmin=0,
            vmax=4,
            extent=(-0.5, w - 0.5, -0.5, h - 0.5),
            interpolation="nearest",
        )
        moving = bool((grid == 4).any())
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(-0.5, h - 0.5)
        if fl.steps:
            pts = [fl.steps[0]["cell"]] + [r["outcome"]["cell"] for r in fl.steps]
            xs, ys = zip(*pts, strict=True)
            ax.plot(xs, ys, "-", color="#1f77b4", lw=1.0, alpha=0.7, label="path")
        if fl.header:
            sx, sy = fl.header["start_cell"]
            ax.plot([sx], [sy], "s", color="#2ca02c", ms=10, label="start")
        finds = [(r["outcome"]["cell"], r["step"]) for r in fl.steps if r.get("found")]
        for (fx, fy), step in finds:
            ax.plot([fx], [fy], "*", color="#d62728", ms=16)
            ax.annotate(
                f"{step}",
                (fx, fy),
                textcoords="offset points",
                xytext=(6, 6),
                fontsize=8,
                color="#d62728",
            )
        if finds:
            ax.plot([], [], "*", color="#d62728", ms=12, label="patient found (step)")
        ax.plot([], [], "s", color="#404040", label="obstacle met")
        if moving:
            ax.plot([], [], "s", color="#a9a9a9", label="obstacle met, moved away")
        if cfg.known_obstacles:
            ax.plot([], [], "s", color="#8a6d3b", label="known obstacle")
        ax.set_xlabel("x (cells, east)")
        ax.set_ylabel("y (cells, north)")
    if fl.tlog is not None and fl.tlog.exists():
        st = tlog_stats(fl.tlog)
        sp = st["setpoints_ned"]
        if sp:
            if geo is not None:
                sp = [geo.ne_to_grid(n, e) for n, e in sp]
            xs, ys = zip(*sp, strict=True)
            ax.plot(xs, ys, "x", color="#ff7f0e", ms=4, alpha=0.6, label="setpoints (tlog)")
        elif cfg is None and st["track_ned"]:
            ns, es = zip(*st["track_ned"], strict=True)
            ax.plot(es, ns, "-", color="#1f77b4", lw=1, label="track (NED, m)")
            ax.set_xlabel("east (m)")
            ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    title = (fl.header or {}).get("mission") or fl.path.name
    ax.set_title(
        f"{title}: {sum(1 for r in fl.steps if r.get('found'))} finds, {len(fl.steps)} steps"
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def _geo_from_settings(settings: dict[str, Any]) -> Any:
    area = (settings.get("mission") or {}).get("area")
    if not area:
        return None
    from bridge import GeoFrame

    return GeoFrame(
        area["lat"],
        area["lon"],
        area["alt_m"],
        area["cell_m"],
        area["width"],
        area["height"],
        heading_deg=area.get("heading_deg", 0.0),
    )


# ----------------------------------------------------------------------------------------------
# Re-stream


def restream(
    tlog: Path, url: str, speed: float = 1.0, stream: IO[str] | None = None
) -> dict[str, Any]:
    """Re-send the vehicle's messages of ``tlog`` to ``url`` at the recorded pace x ``speed``.

    A bare ``HOST:PORT`` means ``udpout:HOST:PORT`` here (ground stations listen; we send).
    Returns counts. Stops at a damaged tail of the tlog, after sending what came before it.
    """
    from bridge.mavlink import parse_url
    from bridge.tlog import IN, read_tlog

    if speed < 0:
        raise user_error("command line", "--speed", f"must be >= 0, got {speed:g}")
    schemes = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")
    bare = not url.startswith(schemes) and not url.startswith("/") and ":" in url
    target = f"udpout:{url}" if bare else url
    parse_url(target)  # one-line BridgeError for a bad URL
    from bridge.mavlink import open_link

    link = open_link(target)
    sent = 0
    t_rec0 = None
    t_wall0 = time.monotonic()
    reader = read_tlog(tlog)
    try:
        for rec in reader:
            if rec.direction != IN:
                continue
            if t_rec0 is None:
                t_rec0 = rec.timestamp
            if speed > 0:
                due = t_wall0 + (rec.timestamp - t_rec0) / speed
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            link.conn.write(rec.msg.get_msgbuf())
            sent += 1
    finally:
        link.close()
    res = {
        "sent": sent,
        "to": target,
        "speed": speed,
        "elapsed_s": time.monotonic() - t_wall0,
        "error": reader.error,
    }
    if stream is not None:
        stream.write(
            f"re-streamed {sent} vehicle messages to {target} in "
            f"{res['elapsed_s']:.2f} s (speed x{speed:g})\n"
        )
        if reader.error:
            stream.write(f"stopped at a damaged record: {reader.error}\n")
    return res


# ----------------------------------------------------------------------------------------------
# Verify


@dataclass
class VerifyResult:
    identical: bool
    steps_checked: int
    first_difference: int | None = None  # step number
    recorded: dict[str, Any] | None = None
    replayed: dict[str, Any] | None = None
    note: str = ""

    def message(self) -> str:
        if self.identical:
            return f"identical: all {self.steps_checked} recorded decisions reproduced{self.note}"
        if self.first_difference is None:
            return f"differs{self.note}"
        return (
            f"differs at step {self.first_difference}: recorded {_fmt_dec(self.recorded)}, "
            f"re-run {_fmt_dec(self.replayed)}{self.note}"
        )


def _fmt_dec(d: dict[str, Any] | None) -> str:
    if d is None:
        return "(none: the flight is over)"
    a = d.get("action", -1)
    name = ACTIONS[a] if 0 <= a < 4 else str(a)
    q = d.get("q")
    qs = "" if q is None else " q=[" + ", ".join(f"{v:.6g}" for v in q) + "]"
    return f"{d.get('phase')} {name} -> {tuple(d.get('target', ()))}{qs}"


def verify(fl: FlightLog) -> VerifyResult:
    """Re-run the planner on the recorded observations (see the module docstring)."""
    from planner.knowledge import KnowledgeBase
    from planner.sr import SRHeuristic

    cfg = fl.config
    if cfg is None or fl.header is None:
        raise user_error(
            str(fl.path),
            "log",
            "no decision log header: --verify needs a flight log directory written by planner fly",
        )
    kb_file = fl.settings.get("kb_before")
    sr = None
    if kb_file:
        p = fl.path / kb_file
        if not p.exists():
            raise user_error(str(p), "file", f"missing: --verify needs the {KB_BEFORE} snapshot")
        kb = KnowledgeBase.load(p, cfg.width, cfg.height)
        if len(kb) and cfg.use_sr:
            sr = SRHeuristic.from_knowledge(kb, cfg.width, cfg.height)
    state = FlightState(cfg, make_flight_learner(cfg, sr))
    x0, y0 = fl.header["start_cell"]
    state.begin(state.state_of(x0, y0), fl.header.get("start_neighbours"))
    for i, rec in enumerate(fl.steps):
        mv = state.next_move()
        want = _rec_key(rec)
        if mv is None:
            return VerifyResult(False, i, rec["step"], want, None)
        got = {
            "phase": mv.phase,
            "action": mv.action,
            "target": list(mv.target),
            "q": None if mv.decision is None else mv.decision["q"],
        }
        if mv.step != rec["step"] or got != want:
            return VerifyResult(False, i, rec["step"], want, got)
        state.apply(mv, Outcome.from_dict(rec["outcome"]))
    note = ""
    if not state.done:
        note = " (the log ends before the flight did: interrupted or killed)"
    elif (fl.path / Q_FINAL).exists():
        import numpy as np

        q = np.load(fl.path / Q_FINAL)
        if q.shape != state.learner.q.shape or not np.array_equal(q, state.learner.q):
            return VerifyResult(
                False,
                len(fl.steps),
                None,
                note=(
                    "; every decision matched but the final Q-table differs from the recorded one"
                ),
            )
        note = "; final Q-table identical bit for bit"
    return VerifyResult(True, len(fl.steps), note=note)


def _rec_key(rec: dict[str, Any]) -> dict[str, Any]:
    dec = rec.get("decision")
    return {
        "phase": rec["phase"],
        "action": rec["action"],
        "target": list(rec["target"]),
        "q": None if dec is None else dec["q"],
    }
