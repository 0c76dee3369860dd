"""Build the user guide's pictures from the FMUs themselves (never drawn by hand).

    python docs/figures/make_figures.py [--output-dir docs/figures]

cart_pole_frame.png (docs/tutorial.md): the tutorial's cart-pole, generated from
examples/cart_pole/cart_pole.py, simulated at its nominal design and at a stiffer
one, drawn from the FMU's own visual description at one instant, with the path of
the pole's tip so far, by the same code as `codesign animate ... --output F.gif`.
"""
import argparse
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CART_POLE = ROOT / "examples" / "cart_pole" / "cart_pole.py"
FRAME_TIME = 0.6          # s: the pole on its way back up, the cart still moving


def cart_pole_frame(output_dir, fmu_dir):
    """Write cart_pole_frame.png into output_dir; returns its path and the drawn points."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from codesign.generator import generate_fmu, load_model
    from codesign.optimizer.animate import scene_from_fmu
    from codesign.optimizer.animate_frames import draw_frame

    built = generate_fmu(load_model(CART_POLE, "state-feedback"), sensitivities="none",
                         output_dir=fmu_dir)
    scene = scene_from_fmu(built.path, [{}], labels=["nominal design"])
    fig, ax = plt.subplots(figsize=(6.4, 3.6), constrained_layout=True)
    shown = draw_frame(ax, scene, FRAME_TIME)
    ax.set_title(f"the tutorial's cart-pole at its nominal design, t = {FRAME_TIME:g} s",
                 fontsize=10)
    path = Path(output_dir) / "cart_pole_frame.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path, shown


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output-dir", default=str(Path(__file__).resolve().parent),
                        help="where the pictures go (default: docs/figures)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path, _ = cart_pole_frame(args.output_dir, tmp)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
