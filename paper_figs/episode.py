"""Redraw an episode figure (and optionally its GIF) from a stored ``episode.json``.

    python paper_figs/episode.py paper_figs/demo/episode.json [--gif]

It never solves anything: it reads the stored record and draws it with
:func:`escortopt.studies.plots.draw_episode` next to the JSON file.
"""

import argparse
import json
from pathlib import Path

from escortopt.studies.plots import draw_episode, write_gif
from escortopt.studies.store import run_script


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("episode", type=Path, help="an episode.json written by 'escortopt run'")
    parser.add_argument("--gif", action="store_true", help="also write the animation")
    args = parser.parse_args()
    data = json.loads(args.episode.read_text())
    png = draw_episode(data, args.episode.with_suffix(".png"))
    print(f"wrote {png}")
    if args.gif:
        gif = args.episode.with_suffix(".gif")
        write_gif(data, gif)
        print(f"wrote {gif}")


if __name__ == "__main__":
    run_script(main)
