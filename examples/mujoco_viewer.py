"""A machine's scene in MuJoCo's own viewer, while its default trial runs (needs a display).

The trial runs through the Gymnasium environment (:class:`hil.gym.HilEnv`, one controller sample
per step, the nominal feedforward as the action); after every sample the passive viewer
(:func:`mujoco.viewer.launch_passive`) shows the plant core's model and data. Without a display
(``DISPLAY`` and ``WAYLAND_DISPLAY`` unset) it says so and exits with status 0: the suite runs it
that way, so the viewer itself is not exercised there.

    python examples/mujoco_viewer.py [--machine NAME_OR_FOLDER] [--small]
"""

from __future__ import annotations

import argparse
import os

import hil


def has_display() -> bool:
    """Whether a native window can open (an X11 or Wayland display)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machine", default="flexible_beam", help="a machine of the library or a machine folder")
    ap.add_argument("--small", action="store_true", help="stop after 50 samples")
    ap.add_argument("--out", default=None, help="(unused: the viewer writes no file)")
    args = ap.parse_args(argv)
    if not has_display():
        print("skipped: no display for mujoco.viewer (DISPLAY and WAYLAND_DISPLAY are unset)")
        return 0
    import mujoco.viewer

    from hil.gym import HilEnv

    env = HilEnv(args.machine, {"initial": "model"})
    setup = hil.build(hil.scenario(machine=args.machine, initial="model"))
    u_ff = setup.learner.feedforward(setup.theta0)
    core = env.port.core
    env.reset(seed=0)
    with mujoco.viewer.launch_passive(core.model, core.data) as viewer:
        for k in range(50 if args.small else env.N):
            *_, terminated, truncated, info = env.step(u_ff[k])
            viewer.sync()
            if terminated or truncated or not viewer.is_running():
                break
    print(f"{env.machine.name}: {info['k']} samples shown")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
