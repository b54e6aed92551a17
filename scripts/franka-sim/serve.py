#!/usr/bin/env python3
"""franka-sim's own server (franka_sim.run_server), bound to one address.

franka-sim 1.1.7's command line has no host option: its server binds 0.0.0.0 for the FCI
port (1337) and the hand's port (1338). This only changes that default to $FRANKA_SIM_HOST
(127.0.0.1 unless set) and hands every argument to the unmodified run_server.main, so the
simulator is reachable from this machine alone.
"""
import os
import sys

import franka_sim.franka_sim_server as fss

HOST = os.environ.get("FRANKA_SIM_HOST", "127.0.0.1")
_init = fss.FrankaSimServer.__init__


def _bound_init(self, *args, **kwargs):
    kwargs.setdefault("host", HOST)
    _init(self, *args, **kwargs)


fss.FrankaSimServer.__init__ = _bound_init

if __name__ == "__main__":
    from franka_sim.run_server import main

    sys.argv[0] = "run-franka-sim-server"
    main()
