"""The shell of the figure tools (tools/plot_*.py): their --seed and --out, and the figure saved there."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def figure_args(doc: str, seed: int, out: str) -> argparse.Namespace:
    """The tool's --seed (default `seed`) and --out (default `out`), its module doc as the help."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=seed)
    parser.add_argument("--out", type=Path, default=Path(out))
    return parser.parse_args()


def save(fig: Figure, out: Path) -> int:
    """Lay the figure out, write it to `out`, say so; the exit code."""
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")
    return 0
