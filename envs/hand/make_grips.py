"""Records the three goal grips (paper Sec. 3.7: "Each goal grip is defined by
demonstrated joint- and sensor space configurations") with a scripted controller in
the same MJX simulator and PD loop as the env, and writes envs/hand/grips.json.

Script (policy steps of 50 ms, the env's own `advance`):
  grip 0 (three_finger): the fingers start just touching the block (proximal 0.35 rad,
      distal at its spring rest 0.4 rad, block at the grasp centre); targets
      (thumb, index, middle) = (thumb_target, 0.6, 0.6) are held for `settle_steps`.
  grip 1 (index_lifted): from the settled grip 0, the index target ramps linearly to
      -0.1 rad over `ramp_steps`, then is held for `settle_steps`.
  grip 2 (middle_lifted): the same with the middle finger.
Each settled state is recorded: qpos, qvel, the PD torques acting, the six hinge angles (j_d), the tactile
arrays (z_d) and the contact flags. The script refuses to write a file in which a grip
dropped the block, is not at rest, or has the wrong contact pattern.

Run:  python -m gexplore.envs.hand.make_grips [--out PATH]
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gexplore.envs.hand import env as env_lib
from gexplore.envs.hand import grips as grips_lib
from gexplore.envs.hand import tactile as tactile_lib

CLOSED = 0.6
LIFTED = -0.1
TOUCH_PROXIMAL = 0.35
DISTAL_REST = 0.4
EXPECTED_CONTACT = np.array([[True, True, True], [True, False, True], [True, True, False]])


def record_grips(
    physics: env_lib.HandPhysics | None = None,
    tactile: tactile_lib.TactileSettings | None = None,
    settle_steps: int = 20,
    ramp_steps: int = 5,
    verbose: bool = True,
) -> grips_lib.GripSet:
    """Runs the scripted demonstrations and returns the recorded `GripSet`."""
    physics = env_lib.HandPhysics() if physics is None else physics
    physics.validate("physics")
    tactile = tactile_lib.TactileSettings() if tactile is None else tactile
    mj = env_lib.load_mj_model()
    layout = env_lib.hand_layout(mj)
    mx = mjx.put_model(mj)
    elements = jnp.asarray(env_lib.tactile_elements(layout, tactile))
    tips = jnp.asarray(layout.tip_geoms)

    step = jax.jit(lambda d, target: env_lib.advance(mx, d, target, physics, layout))
    sense = jax.jit(lambda d: tactile_lib.sense(mx, d, tips, elements, tactile))

    qpos0 = np.zeros(mj.nq)
    qpos0[layout.hinge_qpos] = np.tile([TOUCH_PROXIMAL, DISTAL_REST], 3)
    b = layout.block_qpos
    qpos0[b : b + 3] = layout.grasp_centre
    qpos0[b + 3 : b + 7] = [1.0, 0.0, 0.0, 0.0]
    d_start = mjx.forward(mx, mjx.make_data(mx).replace(qpos=jnp.asarray(qpos0, jnp.float32)))

    def hold(d, target, n):
        for _ in range(n):
            d = step(d, jnp.asarray(target, jnp.float32))
        return d

    def ramp(d, start, end, n):
        for k in range(1, n + 1):
            d = step(d, jnp.asarray(start + (end - start) * k / n, jnp.float32))
        return d

    closed = np.array([physics.thumb_target, CLOSED, CLOSED])
    d0 = hold(d_start, closed, settle_steps)
    settled = [d0]
    pd_targets = [closed]
    for finger in (1, 2):
        lifted = closed.copy()
        lifted[finger] = LIFTED
        d = ramp(d0, closed, lifted, ramp_steps)
        settled.append(hold(d, lifted, settle_steps))
        pd_targets.append(lifted)

    rows = []
    for g, d in enumerate(settled):
        s = sense(d)
        qpos = np.asarray(d.qpos, np.float64)
        qvel = np.asarray(d.qvel, np.float64)
        contact = np.asarray(s.contact)
        block = qpos[b : b + 3]
        speed = float(np.linalg.norm(qvel[layout.block_dof : layout.block_dof + 3]))
        name = grips_lib.GRIP_NAMES[g]
        if verbose:
            print(
                f"{name:14s} joints {np.round(qpos[layout.hinge_qpos], 3)} "
                f"block {np.round(block, 4)} speed {speed:.2e} m/s "
                f"force {np.round(np.asarray(s.normal_force), 2)} N "
                f"tactile max {np.round(np.asarray(s.tactile).max(axis=1), 2)} contact {contact}"
            )
        if not np.array_equal(contact, EXPECTED_CONTACT[g]):
            raise RuntimeError(f"grip {name}: contact pattern {contact}, expected {EXPECTED_CONTACT[g]}")
        if np.linalg.norm(block - layout.grasp_centre) > 0.5 * physics.drop_radius:
            raise RuntimeError(f"grip {name}: block at {block}, too far from the grasp centre")
        if speed > 5e-3:
            raise RuntimeError(f"grip {name}: block still moving at {speed} m/s")
        ctrl = np.asarray(d.ctrl, np.float64)
        rows.append((qpos, qvel, ctrl, qpos[layout.hinge_qpos], np.asarray(s.tactile, np.float64), contact))

    return grips_lib.GripSet(
        names=grips_lib.GRIP_NAMES,
        pd_targets=np.stack(pd_targets),
        qpos=np.stack([r[0] for r in rows]),
        qvel=np.stack([r[1] for r in rows]),
        ctrl=np.stack([r[2] for r in rows]),
        joints=np.stack([r[3] for r in rows]),
        tactile=np.stack([r[4] for r in rows]),
        contact=np.stack([r[5] for r in rows]),
        settings=env_lib.settings_record(physics, tactile),
        model_sha256=grips_lib.xml_sha256(),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=grips_lib.GRIPS_PATH, help="output JSON file")
    args = parser.parse_args(argv)
    grips = record_grips()
    grips_lib.save_grips(grips, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
