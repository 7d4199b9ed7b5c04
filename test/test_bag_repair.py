"""`par4 bag repair` / `par4 bag info`: a killed recording made readable again, in place.

A complete synthetic bag is cut at many points (as a SIGKILL leaves it: no metadata.yaml, no
summary, a partial last chunk); repair must keep exactly the messages of the chunks that were
complete before the cut (nothing invented, nothing lost), with their log and publish times and
sequence numbers, and both rosbags' AnyReader and mcap's seeking reader must open the result.
A SIGKILLed recorder (test_recorder.py's kill domain) is repaired the same way.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.highlevel import AnyReader

from par4_msgs_py import wiring
from par4_tools import bag, bag_tool

REPO = Path(__file__).resolve().parent.parent
JS, CS = wiring.TOPICS["joint_states"].name, wiring.TOPICS["controller_state"].name
CUSTOM = {"case": "case1_nominal", "controller": "spd_tde", "note": "kept from the sidecar"}


def payload(topic: str, i: int) -> bytes:
    T = bag.typestore().types
    if topic == JS:
        msg = T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id=""),
            name=list(wiring.JOINT_NAMES), position=np.full(4, float(i)), velocity=np.zeros(4), effort=np.zeros(4))
        return bag.serialize(msg, "sensor_msgs/msg/JointState")
    msg = T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.full(40, float(i)))
    return bag.serialize(msg, "std_msgs/msg/Float64MultiArray")


def write_complete(path: Path, n: int = 600) -> None:
    """Two streams with distinct log / publish times and sequences; 4 KiB chunks, so that the cut
    points below fall in many different places."""
    with bag.BagWriter(path, CUSTOM, chunk_bytes=4096) as w:
        for key in wiring.RECORDED:  # every recorded topic, as the recorder adds them
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        for i in range(n):
            for k, topic in enumerate((JS, CS)):
                log = 10**9 + 1_000_000 * i + k
                w.write(topic, log, payload(topic, i), publish_time_ns=log - 300, sequence=i + 1)


def complete_chunk_messages(mcap: Path, cut: int) -> list[tuple[int, int, int, int, bytes]]:
    """(channel, log, publish, sequence, data) of every chunk that lies wholly before `cut`, read
    from the intact file through its own summary (an independent route to what repair must keep)."""
    out = []
    with mcap.open("rb") as f:
        summary = make_reader(f).get_summary()
        channels = {cid: ch.topic for cid, ch in summary.channels.items()}
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if ci.chunk_start_offset + ci.chunk_length > cut:
                break
            f.seek(ci.chunk_start_offset)
            chunk = next(r for r in StreamReader(f, skip_magic=True, emit_chunks=True).records
                         if isinstance(r, Chunk))
            for rec in breakup_chunk(chunk):
                if isinstance(rec, Message):
                    out.append((channels[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence, rec.data))
    return out


def kill_like(src: Path, dst: Path, cut: int) -> None:
    """dst: the bag src as a SIGKILL at byte `cut` would leave it (no metadata.yaml, sidecar open)."""
    shutil.copytree(src, dst)
    (dst / "metadata.yaml").unlink()
    mcap = bag.mcap_file(dst)
    mcap.write_bytes(mcap.read_bytes()[:cut])
    side = json.loads((dst / bag.SIDECAR).read_text())
    side["closed"] = False
    (dst / bag.SIDECAR).write_text(json.dumps(side))


def read_both(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    """Every message via mcap's seeking reader (with publish time, sequence), checked against
    rosbags' AnyReader (topic, log time, bytes) and the bag's metadata counts."""
    with bag.mcap_file(path).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
               for _, c, m in reader.iter_messages(log_time_order=False)]
        assert summary.statistics.message_count == len(got)
    with AnyReader([path]) as reader:
        ros = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(ros) == sorted((t, log, d) for t, log, _, _, d in got)
    info = bag.read_info(path)
    counts = {t: sum(1 for g in got if g[0] == t) for t in info.topics}
    assert {t: i.count for t, i in info.topics.items()} == counts
    assert json.loads(info.custom_data["par4.message_counts"]) == counts
    return got


@pytest.fixture(scope="module")
def complete(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("repair") / "run"
    write_complete(path)
    return path


def test_repair_keeps_exactly_the_complete_chunks(complete, tmp_path):
    mcap = bag.mcap_file(complete)
    size = mcap.stat().st_size
    with mcap.open("rb") as f:
        chunk_ends = sorted(c.chunk_start_offset + c.chunk_length for c in make_reader(f).get_summary().chunk_indexes)
    # Mid-chunk, right at a chunk's end, one byte short of it, inside the message index that
    # follows a chunk, and at the start of the summary; plus a file holding only its header.
    cuts = sorted({chunk_ends[3] - 1, chunk_ends[3], chunk_ends[3] + 5, (chunk_ends[5] + chunk_ends[6]) // 2,
                   chunk_ends[-1] + 40, size - 100, 30})
    for cut in cuts:
        killed = tmp_path / f"cut_{cut}"
        kill_like(complete, killed, cut)
        assert bag.needs_repair(killed) and bag_tool.describe(killed).needs_repair
        with pytest.raises(bag.BagError, match="par4 bag repair"):
            list(bag.iter_raw(killed))
        result = bag_tool.repair(killed)
        assert result.repaired and bag.needs_repair(killed) is None, cut
        expected = complete_chunk_messages(mcap, cut)
        got = read_both(killed)
        assert got == expected, cut  # same messages, times, sequences and bytes, in file order
        assert result.messages == len(expected)
        info = bag.read_info(killed)
        for key, value in CUSTOM.items():
            assert info.custom_data[key] == value
        repair_note = json.loads(info.custom_data["par4.repair"])
        assert repair_note["backup"] == result.backup.name and "metadata.yaml" in repair_note["reason"]
        if cut > 30:  # (a file cut inside its header announces nothing)
            assert set(info.topics) == {wiring.TOPICS[k].name for k in wiring.RECORDED}
            assert info.topics[JS].qos == wiring.TOPICS["joint_states"].qos  # the recorded offered QoS
        # The original bytes are kept beside it, and a second repair changes nothing.
        assert result.backup.read_bytes() == mcap.read_bytes()[:cut]
        assert not bag_tool.repair(killed).repaired
    assert bag_tool.describe(complete).needs_repair is None


def test_bag_cli_info_and_repair(complete, tmp_path):
    killed = tmp_path / "killed"
    mcap = bag.mcap_file(complete)
    kill_like(complete, killed, mcap.stat().st_size // 2)
    env_cmd = [sys.executable, "-m", "par4_tools.cli", "bag"]
    before = subprocess.run([*env_cmd, "info", str(killed)], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert before.returncode == 0, before.stderr
    assert "needs repair: YES" in before.stdout and f"par4 bag repair {killed}" in before.stdout
    assert "note: kept from the sidecar" in before.stdout
    fixed = subprocess.run([*env_cmd, "repair", str(killed)], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert fixed.returncode == 0 and "repaired" in fixed.stdout, fixed.stderr
    after = subprocess.run([*env_cmd, "info", str(killed)], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert "needs repair: no" in after.stdout
    n = sum(1 for _ in bag.iter_raw(killed))
    assert f"messages: {n}," in after.stdout and 0 < n < 1200


def test_play_refuses_an_unrepaired_bag_naming_the_fix(complete, tmp_path, ros_env):
    killed = tmp_path / "killed"
    kill_like(complete, killed, bag.mcap_file(complete).stat().st_size // 2)
    proc = subprocess.run([sys.executable, "-m", "par4_tools.play", str(killed)], capture_output=True, text=True,
                          timeout=120, cwd=REPO, env=ros_env)
    assert proc.returncode == 2
    assert f"par4 bag repair {killed}" in proc.stderr


def test_a_bag_read_whole_comes_in_the_order_of_mcaps_time_ordered_reader(tmp_path):
    """bag.read_raw (file order, sorted by log time) against iter_raw (mcap's heap): the same
    messages in the same order, with log times out of file order, equal ones, and across chunks."""
    path = tmp_path / "shuffled"
    rng = np.random.default_rng(3)
    with bag.BagWriter(path, CUSTOM, chunk_bytes=2048) as w:
        for key in wiring.RECORDED:
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        for i in range(400):
            topic = (JS, CS)[int(rng.integers(2))]
            log = 10**9 + 1_000_000 * int(rng.integers(0, 60))  # many equal, most out of order
            w.write(topic, log, payload(topic, i), publish_time_ns=log + i, sequence=i + 1)
    key = [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, bytes(m.data)) for m in bag.iter_raw(path)]
    assert [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, bytes(m.data)) for m in bag.read_raw(path)] == key
    assert [k[1] for k in key] == sorted(k[1] for k in key) and len(key) == 400
    only = [m.sequence for m in bag.read_raw(path, [CS])]
    assert only == [k[3] for k in key if k[0] == CS]


def test_a_message_record_is_the_one_rosbags_writes_field_by_field():
    """The recorder's packed Message record (bag._MESSAGE_HEAD) against rosbags' own writers: the
    same bytes, sequence wrapped to 32 bits, for any payload length."""
    from io import BytesIO

    from rosbags.rosbag2.storage_mcap import write_record, write_uint16, write_uint32, write_uint64

    cases = ((1, 7, 10**18, 10**18 - 5, b""), (300, 2**32 + 9, 1, 2, bytes(range(256)) * 3))
    for channel, seq, log, pub, data in cases:
        rec = BytesIO()
        write_uint16(rec, channel)
        write_uint32(rec, seq & 0xFFFFFFFF)
        write_uint64(rec, log)
        write_uint64(rec, pub)
        rec.write(data)
        want = BytesIO()
        write_record(want, 0x05, rec)
        got = bag._MESSAGE_HEAD.pack(0x05, 22 + len(data), channel, seq & 0xFFFFFFFF, log, pub) + data
        assert got == want.getvalue()
