"""`par4 bag info BAG` and `par4 bag repair BAG`: inspect a bag, and make a killed recording whole.

A SIGKILLed (or crashed) recorder leaves its MCAP without summary and footer and the bag without
metadata.yaml: neither rosbags nor mcap's seeking reader opens it. `repair` rewrites it in place
from every complete chunk (bag.recover: nothing after the last complete record is kept or invented),
keeping log times, publish times and sequence numbers, the channels' offered QoS and the custom data
of the recorder's sidecar. Crash-safe: the original file stays as `<name>.mcap.unrepaired` (a hard
link, else a copy), the repaired file is built beside it and moved over the original name with one
atomic rename, and metadata.yaml is written last, so an interrupted repair leaves either the old or
the new file under the bag's name, and running `repair` again finishes the job.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from . import bag

BACKUP_SUFFIX = ".unrepaired"
WORK_DIR = ".par4_repair"


@dataclass
class Description:
    """What `par4 bag info` prints: from metadata.yaml, or from a scan of a bag that needs repair."""

    path: Path
    needs_repair: str | None
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # name -> (type, count)
    start_ns: int = 0
    duration_ns: int = 0
    custom_data: dict[str, str] = field(default_factory=dict)
    flushed_counts: dict[str, int] = field(default_factory=dict)  # the sidecar's, at the last flush

    @property
    def messages(self) -> int:
        return sum(n for _, n in self.topics.values())


def describe(path: str | Path) -> Description:
    path = Path(path)
    reason = bag.needs_repair(path)
    side = bag.sidecar(path)
    flushed = {str(k): int(v) for k, v in side.get("counts", {}).items()}
    if reason is None:
        info = bag.read_info(path)
        return Description(path, None, {t.name: (t.msgtype, t.count) for t in info.topics.values()},
                           info.start_ns, info.duration_ns, info.custom_data, flushed)
    counts: Counter[str] = Counter()
    types: dict[str, str] = {t: m for t, (m, _) in bag.recovered_channels(path).items()}
    first = last = None
    for m in bag.recover(path):
        counts[m.topic] += 1
        types.setdefault(m.topic, m.msgtype)
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
    topics = {t: (types[t], counts.get(t, 0)) for t in types}
    return Description(path, reason, topics, first or 0, (last - first) if first is not None else 0,
                       {str(k): str(v) for k, v in side.get("custom_data", {}).items()}, flushed)


@dataclass(frozen=True)
class RepairResult:
    path: Path
    repaired: bool  # False: the bag was complete already, nothing was touched
    reason: str | None  # why it needed repair
    messages: int = 0  # messages in the repaired bag
    backup: Path | None = None


def repair(path: str | Path) -> RepairResult:
    """Rewrite a killed recording in place (see the module doc); a complete bag is left alone."""
    path = Path(path)
    if not path.is_dir():
        raise bag.BagError(f"{path}: not a bag directory")
    reason = bag.needs_repair(path)
    if reason is None:
        return RepairResult(path, False, None)
    target = bag.mcap_file(path)
    backup = target.with_name(target.name + BACKUP_SUFFIX)
    if not backup.exists():  # a second run after an interrupted repair keeps the first backup
        try:
            os.link(target, backup)
        except OSError:
            shutil.copy2(target, backup)
    work = path / WORK_DIR
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    # The rebuilt bag lives in a folder named like the original file, so its MCAP and its
    # metadata.yaml carry the original file name.
    rebuilt = work / target.stem
    flushed = bag.sidecar(path).get("counts", {})
    n = bag.reindex(backup, rebuilt, extra_custom={
        "par4.recovered_from": backup.name,
        "par4.repair": json.dumps({"reason": reason, "backup": backup.name,
                                   "counts_at_last_flush": flushed}, sort_keys=True),
    })
    os.replace(rebuilt / target.name, target)  # atomic: the bag's file is the old one or the new one
    os.replace(rebuilt / bag.SIDECAR, path / bag.SIDECAR)
    os.replace(rebuilt / "metadata.yaml", path / "metadata.yaml")  # last: "repaired" from now on
    shutil.rmtree(work, ignore_errors=True)
    return RepairResult(path, True, reason, n, backup)


def _print_info(d: Description) -> None:
    print(f"bag: {d.path}")
    if d.needs_repair:
        print(f"needs repair: YES ({d.needs_repair}); run `par4 bag repair {d.path}`.")
        print("  counts below: the messages in complete chunks, which repair keeps")
    else:
        print("needs repair: no")
    print(f"messages: {d.messages}, start {d.start_ns * 1e-9:.9f} s, duration {d.duration_ns * 1e-9:.3f} s")
    width = max((len(t) for t in d.topics), default=5)
    print("topics:")
    for name, (msgtype, count) in sorted(d.topics.items()):
        flushed = d.flushed_counts.get(name)
        note = f"  (sidecar at last flush: {flushed})" if d.needs_repair and flushed is not None else ""
        print(f"  {name:<{width}}  {count:>8}  {msgtype}{note}")
    print("custom data:")
    for key, value in sorted(d.custom_data.items()):
        print(f"  {key}: {value}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="par4 bag", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("info", help="topics, counts, duration, custom data, whether it needs repair").add_argument(
        "bag", type=Path)
    sub.add_parser("repair", help="make a killed recording readable again, in place").add_argument(
        "bag", type=Path)
    ns = p.parse_args(argv)
    try:
        if ns.cmd == "info":
            _print_info(describe(ns.bag))
            return 0
        result = repair(ns.bag)
    except (bag.BagError, OSError) as exc:
        print(f"[par4 bag] {exc}", file=sys.stderr)
        return 2
    if not result.repaired:
        print(f"[par4 bag] {result.path}: complete already, nothing to repair")
    else:
        print(f"[par4 bag] {result.path}: repaired ({result.reason}); {result.messages} messages kept, "
              f"original kept as {result.backup}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
