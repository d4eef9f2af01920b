"""Drop a garment from a mesh file onto the round-bar hanger and plot its centre of mass.

    python examples/drop_garment.py                       # tshirt.obj, 8 drops
    python examples/drop_garment.py my_shirt.obj --scale 0.01 --n 32

The `Simulator` runs the paper-text protocol (hold by one vertex, settle, take
the depth image, release, 51 frames) on a batch of trials, one per seed, and
returns their arrays. --quick uses the tiny preset's time steps (seconds).
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hangnet  # noqa: E402
from hangnet.config.scene import GarmentConfig  # noqa: E402
from hangnet.sim.sampling import sample_seeds  # noqa: E402

HERE = Path(__file__).parent


def main() -> None:
    args = parse_args()
    cfg = hangnet.preset("tiny" if args.quick else "paper-text")
    garment = GarmentConfig(kind="mesh", mesh_path=str(args.mesh), mesh_scale=args.scale,
                            mass_kg=args.mass_kg)  # fmt: skip
    cfg = cfg.model_copy(update={"garment": garment}).with_seed(args.seed)
    batch = hangnet.Simulator(cfg).run(sample_seeds(cfg.seed, np.arange(args.n)))

    t = np.arange(batch.com.shape[1]) * cfg.protocol.frame_dt_s
    fig, ax = plt.subplots(figsize=(6, 4))
    for com, floor, ok in zip(batch.com, batch.floor, batch.status == 1):
        if ok:
            ax.plot(t, com[:, 2], color="tab:red" if floor else "tab:green", lw=1)
    ax.axhline(cfg.protocol.floor_threshold_m, color="grey", ls=":", label="floor threshold")
    ax.set(xlabel="time after release (s)", ylabel="CoM height (m)",
           title=f"{Path(args.mesh).name}: green hanged, red floor")  # fmt: skip
    ax.legend()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "com.png", dpi=120, bbox_inches="tight")
    np.savez(out / "drops.npz", com=batch.com, floor=batch.floor, status=batch.status)
    hanged = int(((batch.status == 1) & ~batch.floor).sum())
    print(f"{hanged} of {args.n} hanged; wrote {out / 'com.png'}")


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mesh", nargs="?", default=HERE / "tshirt.obj", help="OBJ or PLY")
    parser.add_argument("--scale", type=float, default=1.0, help="mesh units to metres")
    parser.add_argument("--mass-kg", type=float, default=0.15, help="the garment's mass")
    parser.add_argument("--n", type=int, default=8, help="drops, one per seed")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pins")
    parser.add_argument("--quick", action="store_true", help="tiny preset's time steps")
    parser.add_argument("--out", default="example-run", help="folder for com.png and drops.npz")
    return parser.parse_args()


if __name__ == "__main__":
    main()
