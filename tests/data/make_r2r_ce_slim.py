"""Derive the slimmed R2R-CE test data from the originals.

Origin: shared/data/r2r_ce/OpenNav_100.json.gz (the 100 R2R-CE val-unseen episodes that
Open-Nav, SmartWay and Fast-SmartWay evaluate on, VLN-CE's episode format) and
shared/data/r2r_ce/val_unseen_gt.json.gz (VLN-CE's val-unseen ground truth).

Slimming: the episodes keep every field but the tokenizer vocabulary (``instruction_vocab``)
and each instruction's ``instruction_tokens``; the ground truth keeps the 100 episodes' ids
only, with ``locations`` (nDTW's reference) and ``forward_steps``, without ``actions``.

    python tests/data/make_r2r_ce_slim.py ../shared/data/r2r_ce tests/data
"""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path


def main(source: str, target: str) -> None:
    src, dst = Path(source), Path(target)
    with gzip.open(src / "OpenNav_100.json.gz", "rt", encoding="utf-8") as handle:
        episodes = json.load(handle)["episodes"]
    for episode in episodes:
        episode["instruction"].pop("instruction_tokens", None)
    with gzip.open(src / "val_unseen_gt.json.gz", "rt", encoding="utf-8") as handle:
        gt = json.load(handle)
    ids = {str(e["episode_id"]) for e in episodes}
    slim_gt = {
        k: {"locations": v["locations"], "forward_steps": v["forward_steps"]}
        for k, v in gt.items()
        if k in ids
    }
    with gzip.open(
        dst / "r2r_ce_opennav100.json.gz", "wt", encoding="utf-8", compresslevel=9
    ) as handle:
        json.dump({"episodes": episodes}, handle, separators=(",", ":"))
    with gzip.open(
        dst / "r2r_ce_opennav100_gt.json.gz", "wt", encoding="utf-8", compresslevel=9
    ) as handle:
        json.dump(slim_gt, handle, separators=(",", ":"))
    print(f"{len(episodes)} episodes, {len(slim_gt)} ground-truth entries written to {dst}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
