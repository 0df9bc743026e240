"""Redraw an episode figure (and optionally its GIF) from a stored ``episode.json``.

    python paper_figs/episode.py paper_figs/demo [--out paper_figs/demo/episode.png] [--gif]

Takes the directory ``escortopt run --out DIR`` wrote or the ``episode.json`` in it alike.
It never solves anything: it reads the stored record and draws it with
:func:`escortopt.studies.plots.draw_episode` (by default next to the JSON file; the GIF
beside the figure).
"""

import argparse
import json
from pathlib import Path

from escortopt.params import ConfigError
from escortopt.studies.plots import draw_episode, write_gif
from escortopt.studies.store import run_script


def read_episode(path: Path) -> dict:
    """The stored episode; a one-line ConfigError for a path that is missing or not an episode."""
    if not path.exists():
        where = f"no episode.json in {path.parent}" if path.name == "episode.json" else "no such file or directory"
        raise ConfigError(f"{path}: {where} (give the directory 'escortopt run --out DIR' wrote, or its episode.json)")
    if not path.is_file():
        raise ConfigError(f"{path}: not an episode (not a regular file)")
    try:
        data = json.loads(path.read_bytes())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:  # (not UTF-8, or not JSON)
        raise ConfigError(f"{path}: not an episode (not JSON: {exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("record"), dict):
        raise ConfigError(f"{path}: not an episode (no 'record'; an episode.json is written by 'escortopt run')")
    return data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("episode", type=Path, metavar="EPISODE",
                        help="the directory 'escortopt run --out DIR' wrote, or the episode.json in it")
    parser.add_argument("--out", type=Path, default=None,
                        help="the figure to write (default: episode.png beside the episode.json)")
    parser.add_argument("--gif", action="store_true", help="also write the animation (beside the figure, .gif)")
    args = parser.parse_args()
    episode = args.episode / "episode.json" if args.episode.is_dir() else args.episode
    data = read_episode(episode)
    out = args.out if args.out is not None else episode.with_suffix(".png")
    png = draw_episode(data, out)
    print(f"wrote {png}")
    if args.gif:
        gif = out.with_suffix(".gif")
        write_gif(data, gif)
        print(f"wrote {gif}")


if __name__ == "__main__":
    run_script(main)
