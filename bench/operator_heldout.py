"""The simulated operator of ``make loop`` on the held-out frames, recorded with one model, per merged box.

``make model-sds`` leaves a workspace with the ``val`` and ``test`` missions (the halves of the held-out
part of ``harvest.model.sds_split``, ingested with their labels; ``--mission``, default ``test``). This
records one's frames with ``--model`` into a
copy of that mission (the labels stay ground truth, the model's boxes come beside them) and counts the
corrections bench/loop_operator.py's operator makes per frame: with no merge, and with each box rule
on the same clusters.

    .venv/bin/python bench/operator_heldout.py --workspace /tmp/harvest-model-sds/ws
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_operator import KINDS, count_without_review  # noqa: E402

from harvest import children  # noqa: E402
from harvest.classes import load_taxonomy  # noqa: E402
from harvest.evaluate.report import ground_truth  # noqa: E402
from harvest.onboard.run import REAL_WEIGHTS  # noqa: E402
from harvest.store import MissionStore  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workspace", type=Path, default=Path("/tmp/harvest-model-sds/ws"))
    p.add_argument("--model", type=Path, default=REAL_WEIGHTS)
    p.add_argument("--mission", default="test", help="the held-out half: val or test (make model-sds ingests both)")
    a = p.parse_args(argv)
    source = a.workspace / "missions" / a.mission
    if not source.is_dir():
        print(f"error: {source}: no {a.mission} mission (run make model-sds first)", file=sys.stderr)
        return 2
    taxonomy = load_taxonomy()
    with tempfile.TemporaryDirectory(prefix="harvest-operator-") as tmp:
        ws = Path(tmp) / "ws"
        shutil.copytree(source, ws / "missions" / a.mission)
        frames = Path(tmp) / "frames"
        frames.mkdir()
        view = MissionStore.open(source).view()
        for f in view.frames():
            shutil.copy(source / f.original, frames / f"{f.frame_id}{Path(f.original).suffix}")
        out = children.run([sys.executable, "-m", "harvest.cli", "record", str(frames), "--mission", a.mission,
                            "--workspace", str(ws), "--quiet", "--model", str(a.model)])
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            return 1
        print(out.stdout.strip())
        store = MissionStore.open(ws / "missions" / a.mission)
        truth = {f.frame_id: (b, c) for f, b, c in ground_truth(store, taxonomy)}
        totals = count_without_review(store, truth, taxonomy)
    print("| merged box | corrections a frame | accepted as they are | " + " | ".join(KINDS) + " |")
    print("| --- | ---: | ---: | " + " | ".join("---:" for _ in KINDS) + " |")
    for rule, t in totals.items():
        print(f"| {rule} | {t['per_frame']:.2f} | {t['accept']} | " + " | ".join(str(t[k]) for k in KINDS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))
