"""``luvd dataset info DIR [--json]``: what a dataset holds, and whether all of it is sound.

It reads every file the index names, checks its size and SHA-256 and that
it decodes (PNG, JSON), and summarises: pairs per robot (labelled or not,
sequence gaps), per class, per camera, the time span, and the labellers and
threshold hashes the labels came from. Any bad file or damaged index line
makes the exit status 1, so a script can gate an export or a training run
on it. Remains of an interrupted write (temporary files, files no index
line names, a torn last index line) are reported as warnings: the next
writer to open the directory removes them, and nothing committed is lost.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from luvd.commands import Subcommands
from luvd.dataset import layout
from luvd.dataset.errors import NotADatasetError
from luvd.dataset.index import IndexScan, Record, read_index
from luvd.dataset.verify import check_contents


def add_command(sub: Subcommands) -> None:
    """Register ``dataset info`` on the ``luvd`` subcommand parsers (``sub`` from ``add_subparsers``)."""
    p = sub.add_parser("dataset", help="inspect a dataset directory written by luvd store")
    commands = p.add_subparsers(metavar="DATASET_COMMAND")
    info = commands.add_parser("info", help="counts per class and robot, the time span, and any bad or missing files")
    info.add_argument("dir", type=Path, metavar="DIR", help="the dataset directory")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(run=run_info)


async def run_info(args: argparse.Namespace) -> int:
    """The command: print the summary; 1 if anything is bad."""
    summary = summarize(args.dir)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0 if summary["ok"] else 1


def summarize(root: Path | str, *, threads: int | None = None) -> dict[str, Any]:
    """Check every file and summarise the dataset as a JSON-ready dict (docs/dataset.md)."""
    root = Path(root)
    if not root.is_dir() or not ((root / layout.MARKER).is_file() or (root / layout.INDEX).is_file()):
        raise NotADatasetError(f"{root}: no {layout.MARKER} or {layout.INDEX}; is this a luvd dataset directory?")
    scan = read_index(root)
    pairs, labels = scan.latest(layout.KIND_PAIR), scan.latest(layout.KIND_LABELS)
    records = [*pairs.values(), *labels.values()]
    with ThreadPoolExecutor(max_workers=threads or min(8, os.cpu_count() or 1)) as pool:
        results = list(pool.map(lambda r: check_contents(root, r), records))
    problems = [p for found in results for p in found]
    bad_ids = {rec.pair_id for rec, found in zip(records, results) if found}
    sidecars = _read_label_sidecars(root, labels, bad_ids)
    summary: dict[str, Any] = {
        "root": str(root),
        "pairs": len(pairs),
        "labelled": sum(pid in labels for pid in pairs),
        "unlabelled": sum(pid not in labels for pid in pairs),
        "labels_without_pair": sum(pid not in pairs for pid in labels),
        "robots": _robots(pairs, labels),
        "cameras": dict(Counter(cam for rec in pairs.values() for cam in _cameras(rec))),
        "classes": _classes(sidecars),
        "labellers": _labellers(sidecars),
        "time": _time_span(pairs),
        "bad_files": [p.to_json() for p in problems],
        "bad_index_lines": [{"line": line, "problem": problem} for line, problem in scan.bad_lines],
        "warnings": _warnings(root, scan),
    }
    summary["bad_records"] = len(bad_ids)
    summary["ok"] = not problems and not scan.bad_lines
    return summary


def _cameras(record: Record) -> list[str]:
    suffix = ".std.png"
    return [e.name[: -len(suffix)] for e in record.files if e.name.endswith(suffix)]


def _read_label_sidecars(root: Path, labels: dict[str, Record], bad: set[str]) -> list[dict[str, Any]]:
    sidecars = []
    for pair_id, record in labels.items():
        entry = record.file(layout.LABELS_JSON)
        if pair_id in bad or entry is None:
            continue
        sidecars.append(json.loads((root / entry.path).read_bytes()))
    return sidecars


def _robots(pairs: dict[str, Record], labels: dict[str, Record]) -> dict[str, Any]:
    seqs: dict[str, list[int]] = {}
    labelled: Counter[str] = Counter()
    for pid, record in pairs.items():
        seqs.setdefault(record.robot, []).append(record.seq)
        labelled[record.robot] += pid in labels
    result = {}
    for robot, values in sorted(seqs.items()):
        lo, hi = min(values), max(values)
        result[robot] = {
            "pairs": len(values),
            "labelled": labelled[robot],
            "seq_first": lo,
            "seq_last": hi,
            "seq_missing": hi - lo + 1 - len(set(values)),
        }
    return result


def _classes(sidecars: list[dict[str, Any]]) -> dict[str, Any]:
    """Per class: images labelled, images where it was found, keypoints, failed counts."""
    result: dict[str, dict[str, Any]] = {}
    for sidecar in sidecars:
        for cam in sidecar["cameras"].values():
            for name, entry in cam["classes"].items():
                c = result.setdefault(
                    name,
                    {"kind": entry["kind"], "images": 0, "present": 0, "area_px": 0, "keypoints": 0, "count_failed": 0},
                )
                c["images"] += 1
                c["present"] += entry["area"] > 0
                c["area_px"] += entry["area"]
                c["keypoints"] += len(entry["keypoints"])
                c["count_failed"] += entry["count_ok"] is False
    return dict(sorted(result.items()))


def _labellers(sidecars: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Which code and which colour rules made the labels: mixed rules are worth seeing."""
    counts = Counter((s["labeller_version"], s["threshold_hash"], s["hdr"]) for s in sidecars)
    return [
        {"labeller_version": v, "threshold_hash": h, "hdr": hdr, "pairs": n}
        for (v, h, hdr), n in sorted(counts.items())
    ]


def _time_span(pairs: dict[str, Record]) -> dict[str, Any] | None:
    if not pairs:
        return None
    first = min(r.t for r in pairs.values())
    last = max(r.t for r in pairs.values())
    return {"first": first, "last": last, "span_s": last - first, "first_utc": _iso(first), "last_utc": _iso(last)}


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds")


def _warnings(root: Path, scan: IndexScan) -> list[str]:
    warnings = []
    if scan.torn_bytes:
        warnings.append(
            f"{layout.INDEX}: a torn last line of {scan.torn_bytes} bytes (a write cut short); the next writer drops it"
        )
    referenced = {e.path for r in scan.records for e in r.files}
    temps, stray = 0, 0
    pairs_dir = root / layout.PAIRS
    for path in pairs_dir.glob("*/*/*") if pairs_dir.is_dir() else ():
        if layout.is_temp(path.name):
            temps += 1
        elif path.relative_to(root).as_posix() not in referenced:
            stray += 1
    temps += sum(1 for p in root.iterdir() if layout.is_temp(p.name))
    if temps:
        warnings.append(f"{temps} temporary file(s) of an interrupted write; the next writer removes them")
    if stray:
        warnings.append(
            f"{stray} file(s) no index line names (a commit cut short, or a writer at work); ignored by readers"
        )
    return warnings


def format_summary(s: dict[str, Any]) -> str:
    """The human form of :func:`summarize`'s dict."""
    lines = [
        f"dataset {s['root']}",
        f"  pairs {s['pairs']}: {s['labelled']} labelled, {s['unlabelled']} unlabelled"
        + (f"; labels waiting for their pair: {s['labels_without_pair']}" if s["labels_without_pair"] else ""),
    ]
    if s["time"]:
        t = s["time"]
        lines.append(f"  time {t['first_utc']} .. {t['last_utc']} ({t['span_s']:.0f} s)")
    for robot, r in s["robots"].items():
        gaps = f", {r['seq_missing']} seq missing" if r["seq_missing"] else ""
        lines.append(
            f"  robot {robot}: {r['pairs']} pairs, {r['labelled']} labelled, seq {r['seq_first']}..{r['seq_last']}{gaps}"
        )
    for cam, n in s["cameras"].items():
        lines.append(f"  camera {cam}: {n} pairs")
    for name, c in s["classes"].items():
        extra = f", {c['keypoints']} keypoints, count wrong on {c['count_failed']}" if c["kind"] == "keypoints" else ""
        lines.append(f"  class {name} ({c['kind']}): found on {c['present']} of {c['images']} images{extra}")
    for lab in s["labellers"]:
        lines.append(
            f"  labels by {lab['labeller_version']} thresholds {lab['threshold_hash']} hdr {lab['hdr']}: {lab['pairs']} pairs"
        )
    for w in s["warnings"]:
        lines.append(f"  warning: {w}")
    for b in s["bad_index_lines"]:
        lines.append(f"  BAD {layout.INDEX}:{b['line']}: {b['problem']}")
    for b in s["bad_files"]:
        lines.append(f"  BAD {b['path']}: {b['problem']} (index line {b['index_line']})")
    verdict = "ok" if s["ok"] else f"{len(s['bad_files'])} bad file(s), {len(s['bad_index_lines'])} bad index line(s)"
    lines.append(f"  {verdict}")
    return "\n".join(lines)
