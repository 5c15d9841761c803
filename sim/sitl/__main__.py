"""Child-process entry of the mock (used by :meth:`MockAutopilot.start_in_process`).

Reads a pickled ``{"ctor": {...}, "bind": str, "out": [...]}`` from stdin, binds, prints
``HOST PORT`` on stdout, and runs until stdin is closed (the parent went away or called stop);
then prints its counters as one JSON line.
For a mock on the command line use ``planner sitl``.
"""

from __future__ import annotations

import json
import pickle
import sys
import threading

from sim.sitl.server import MockAutopilot


def main() -> int:
    cfg = pickle.load(sys.stdin.buffer)  # from our own parent process only
    try:
        mock = MockAutopilot(**cfg["ctor"])
        port = mock.serve(cfg["bind"], cfg["out"])
    except Exception as exc:  # tell the parent why, in one line
        print(f"error {exc}", flush=True)
        return 2
    print(f"{mock.host} {port}", flush=True)

    def watch_parent() -> None:
        sys.stdin.buffer.read()  # returns at EOF: the parent closed the pipe or died
        mock._stop.set()

    threading.Thread(target=watch_parent, daemon=True).start()
    mock.run()
    # the parent reads this after closing our stdin: the counters of the run
    print(json.dumps(mock.counters.as_dict()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
