"""A short simulated suction session: print every pick and the success rate.

Two policies on the same seeded scenes: ``random`` (uniform pixels, what an untrained agent
does) and ``heightmap`` (the centre of the tallest blob in the depth heightmap, a hand-written
baseline). Until the CSAR trainer exists this is what ``make demo`` shows.

Usage::

    python recipes/demo_sim.py                # fast mode (kinematic + orthographic), 224x224
    python recipes/demo_sim.py --faithful     # physics motion + 640x480 pinhole camera
    python recipes/demo_sim.py --picks 20 --object-set novel
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from csar_torchrl.envs import SimUR5Env


def heightmap_policy(depth: np.ndarray, min_height: float = 0.01) -> int:
    """Pixel index of the centroid of the highest object surface (a hand-written baseline)."""
    d = depth[0]
    top = d.max()
    if top < min_height:
        return int(np.argmax(d))
    # the connected top surface that contains the highest pixel
    _, labels = cv2.connectedComponents((d > top - 0.003).astype(np.uint8))
    i0, j0 = np.unravel_index(int(np.argmax(d)), d.shape)
    ii, jj = np.nonzero(labels == labels[i0, j0])
    i, j = int(round(ii.mean())), int(round(jj.mean()))
    return i * d.shape[1] + j


def run(policy: str, args) -> float:
    env = SimUR5Env(
        camera="pinhole" if args.faithful else "orthographic",
        motion="physics" if args.faithful else "kinematic",
        object_set=args.object_set,
        num_objects=args.num_objects,
        seed=args.seed,
    )
    env.set_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    h, w = env.workspace.shape
    td = env.reset()
    successes = 0
    start = time.perf_counter()
    for k in range(args.picks):
        if policy == "random":
            action = int(rng.integers(h * w))
        else:
            action = heightmap_policy(td["depth_heightmap"].numpy())
        td["action"] = torch.tensor(action)
        out = env.step(td)["next"]
        ok = bool(out["suction_success"].item())
        successes += ok
        i, j = divmod(action, w)
        print(
            f"[{policy:9s}] pick {k + 1:3d} pixel ({i:3d},{j:3d}) "
            f"{'SUCCESS' if ok else 'fail   '} reward {out['reward'].item():6.0f} "
            f"objects left {out['object_count'].item():2d} "
            f"({env.last_outcome.info.get('seal', 'no contact')})"
        )
        td = env.reset() if out["done"].item() else out
    elapsed = time.perf_counter() - start
    env.close()
    rate = successes / args.picks
    print(f"[{policy:9s}] success rate {rate:.2f} over {args.picks} picks "
          f"({args.picks / elapsed:.1f} picks/s)")
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description="Short simulated UR5 suction session.")
    parser.add_argument("--picks", type=int, default=12)
    parser.add_argument("--faithful", action="store_true")
    parser.add_argument("--object-set", default="cubes", choices=["cubes", "cylinders", "novel"])
    parser.add_argument("--num-objects", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rates = {policy: run(policy, args) for policy in ("random", "heightmap")}
    print("summary:", ", ".join(f"{k} {v:.2f}" for k, v in rates.items()))


if __name__ == "__main__":
    main()
