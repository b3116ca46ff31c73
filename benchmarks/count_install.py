"""How many packages does installing the toolkit bring, by pip's own resolution?

Run: ``python benchmarks/count_install.py [EXTRA ...]``

Asks pip to resolve ``.`` (the base install) and ``.[EXTRA]`` for each extra named (default:
``robot``), as into an empty environment (``--dry-run --ignore-installed --report``: nothing is
installed, the package index is read), and prints the number of distributions each resolution
installs, the toolkit itself included, then the names the extras add. The base install is kept to
at most 36 (issue 25): everything the README's first command needs, and nothing that only a few
users need (yourdfpy, whose ``trimesh[easy]`` brings some 25 packages, is the ``robot`` extra).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASE_LIMIT = 36


def resolved(target: str) -> set[str]:
    """The distributions pip would install for ``target`` into an empty environment."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed"]
        cmd += ["--quiet", "--report", str(report), target]
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        data = json.loads(report.read_text())
    return {item["metadata"]["name"].lower() for item in data["install"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("extras", nargs="*", default=["robot"])
    args = parser.parse_args()
    base = resolved(".")
    verdict = "ok" if len(base) <= BASE_LIMIT else f"over the limit of {BASE_LIMIT}"
    print(f"base install: {len(base)} packages, the toolkit included ({verdict})")
    for extra in args.extras:
        with_extra = resolved(f".[{extra}]")
        added = sorted(with_extra - base)
        print(f"[{extra}]: {len(with_extra)} packages, {len(added)} more: {', '.join(added)}")
    return 0 if len(base) <= BASE_LIMIT else 1


if __name__ == "__main__":
    sys.exit(main())
