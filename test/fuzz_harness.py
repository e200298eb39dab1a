"""Hostile URDFs and bags, generated from real ones, and the promises checked on each.

Used by test/test_fuzz_inputs.py (a bounded number of cases on every ``make test``) and by
bench/fuzz.py (many more, with counts). Every case is deterministic given its seed.

URDF cases (mutations of the PR2 arm and of example-robot-data arms, :func:`urdf_cases`):
hostile numbers put in an origin, axis or limit (1e308, nan, inf, 1e-320, "1_0", "0x10", the
range bounds and just beyond them), structural edits (an element removed, a joint type
changed, parent and child swapped, a joint duplicated), byte flips and truncations, a joint
replaced by a run of 20-400 joints, a joint renamed like another element's key (``base/rz``).
Promise (:func:`check_urdf`): ``load_urdf(text).chain(base, tip)`` returns a chain of at most
MAX_CHAIN_JOINTS joints or raises UrdfError/ModelError with one line, never anything else; the
model's element keys and columns are unique or the model is refused with one line; an
accepted chain has finite twists and frames and unit axes; its margins are a result with
finite lambda_min or a KinematicsError; and, for number mutations Pinocchio also accepts,
lambda_min equals Pinocchio's (independent URDF parser and kinematics).

Bag cases (mutations of a recorded MCAP file, :func:`bag_cases`): truncation at and around
every chunk boundary, bit flips anywhere, the opcode byte and the length field of every
record changed. Promise (:func:`check_bag`): reading never raises except BagError at open,
never hangs; every message read is a message of the intact file (same topic, log time and
bytes); with an intact summary, the messages read are exactly those of the chunks the
``mcap`` library can read from the damaged bytes, and every other indexed chunk is in
``report.damaged``; without one, at least every chunk before the first damaged byte is read;
and fewer messages than the intact file holds is never reported as a complete read.
"""
from __future__ import annotations

import io
import math
import random
import re
import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------------------------------------
# results


@dataclass
class Tally:
    """Cases run and promises broken, by kind."""
    cases: dict = field(default_factory=dict)
    outcomes: dict = field(default_factory=dict)
    violations: list = field(default_factory=list)

    def count(self, kind: str, outcome: str) -> None:
        self.cases[kind] = self.cases.get(kind, 0) + 1
        key = f"{kind}: {outcome}"
        self.outcomes[key] = self.outcomes.get(key, 0) + 1

    def violate(self, case: str, what: str) -> None:
        self.violations.append(f"{case}: {what}")

    @property
    def total(self) -> int:
        return sum(self.cases.values())


def run_with_timeout(fn: Callable[[], object], timeout: float):
    """(finished, value or exception): ``fn()`` in a thread, abandoned after ``timeout`` s (a
    hang is then reported, the thread left behind as a daemon)."""
    box: dict = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - the caller judges it
            box["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        return False, None
    return True, box.get("error", box.get("value"))


# ----------------------------------------------------------------------------------------------
# URDFs

HOSTILE_NUMBERS = ["1e308", "-1e308", "1e300", "nan", "NaN", "inf", "-inf", "1e-320", "-0.0",
                   "0", "1e4", "10000.0001", "-1e4", "99.9", "100.0001", "1e16", "1.1e16",
                   "1e400", "1_0", "0x10", "1e", "", " ", "+", "--1", "1.2.3", "١", "1e-300",
                   "123456789012345678901234567890", "3.4028235e38", "2.2250738585072014e-308"]
_ATTR = re.compile(r'(xyz|rpy|lower|upper|velocity)="([^"]*)"')
_JOINT_TYPES = ["revolute", "continuous", "prismatic", "fixed", "floating", "planar", "screw",
                ""]


@dataclass
class UrdfCase:
    name: str
    text: str
    base: str
    tip: str
    numeric: bool  # a number mutation (candidates for the Pinocchio comparison)


def _numbers(text: str, rng: random.Random) -> str:
    spots = list(_ATTR.finditer(text))
    m = rng.choice(spots)
    parts = m.group(2).split()
    if not parts:
        parts = ["0"]
    k = rng.randrange(len(parts))
    parts[k] = rng.choice(HOSTILE_NUMBERS)
    return text[:m.start(2)] + " ".join(parts) + text[m.end(2):]


def _in_range_numbers(text: str, rng: random.Random) -> str:
    """A finite, in-range but unusual value (Pinocchio should agree on lambda_min)."""
    spots = [m for m in _ATTR.finditer(text) if m.group(1) in ("xyz", "rpy")]
    m = rng.choice(spots)
    parts = m.group(2).split() or ["0", "0", "0"]
    k = rng.randrange(len(parts))
    parts[k] = repr(rng.choice([rng.uniform(-3, 3), rng.uniform(-50, 50), 1e-12, -2.5e-7]))
    return text[:m.start(2)] + " ".join(parts) + text[m.end(2):]


def _axis(text: str, rng: random.Random) -> str:
    spots = list(re.finditer(r'<axis xyz="([^"]*)"', text))
    if not spots:
        return text
    m = rng.choice(spots)
    scale = rng.choice([1e308, 1e-320, 1e-300, 1e300, 7.0, -1e200])
    v = [rng.choice([0.0, 1.0, -1.0, rng.uniform(-1, 1)]) * scale for _ in range(3)]
    return text[:m.start(1)] + " ".join(repr(x) for x in v) + text[m.end(1):]


def _structure(text: str, rng: random.Random) -> str:
    op = rng.randrange(5)
    joints = list(re.finditer(r"<joint\b.*?</joint>", text, flags=re.S))
    if not joints:
        return text
    j = rng.choice(joints)
    body = j.group(0)
    if op == 0:  # drop a sub-element
        subs = list(re.finditer(r"<(limit|axis|origin|parent|child)\b[^>]*/>", body))
        if subs:
            s = rng.choice(subs)
            body = body[:s.start()] + body[s.end():]
    elif op == 1:  # change the type
        body = re.sub(r'type="[^"]*"', f'type="{rng.choice(_JOINT_TYPES)}"', body, count=1)
    elif op == 2:  # swap parent and child
        p = re.search(r'<parent link="([^"]*)"', body)
        c = re.search(r'<child link="([^"]*)"', body)
        if p and c:
            body = body.replace(f'<parent link="{p.group(1)}"', "<parent link=\"\x00\"")
            body = body.replace(f'<child link="{c.group(1)}"', f'<child link="{p.group(1)}"')
            body = body.replace("<parent link=\"\x00\"", f'<parent link="{c.group(1)}"')
    elif op == 3:  # duplicate the joint
        body = body + body
    else:  # a mimic tag
        body = body.replace("</joint>", '<mimic joint="x"/></joint>')
    return text[:j.start()] + body + text[j.end():]


def _bytes(text: str, rng: random.Random) -> str:
    data = bytearray(text.encode("utf-8"))
    op = rng.randrange(3)
    if op == 0:
        for _ in range(rng.randint(1, 4)):
            k = rng.randrange(len(data))
            data[k] ^= 1 << rng.randrange(8)
    elif op == 1:
        data = data[:rng.randrange(len(data))]
    else:
        k = rng.randrange(len(data))
        data[k:k] = rng.choice([b"<", b"&", b"\x00", b"]]>", b"<!DOCTYPE x>", b"\xff\xfe"])
    return data.decode("utf-8", "replace")


def _long_chain(text: str, rng: random.Random) -> str:
    """A joint of the file replaced by a run of 20-400 revolute joints in series (issue 16:
    300 joints between base and tip took the live monitor down)."""
    joints = [m for m in re.finditer(r"<joint\b.*?</joint>", text, flags=re.S)
              if re.search(r'type="(revolute|continuous|prismatic)"', m.group(0))]
    if not joints:
        return text
    j = rng.choice(joints)
    child = re.search(r'<child link="([^"]*)"', j.group(0))
    if child is None:
        return text
    count = rng.choice([20, 99, 100, 101, 150, 400])
    tag = f"fz{rng.randrange(10**6)}"
    links = [f"{tag}_l{k}" for k in range(count - 1)]
    first = j.group(0).replace(f'<child link="{child.group(1)}"', f'<child link="{links[0]}"')
    parents, children = links, links[1:] + [child.group(1)]
    run = "".join(f'<link name="{ln}"/>' for ln in links) + "".join(
        f'<joint name="{tag}_j{k}" type="revolute"><parent link="{a}"/><child link="{b}"/>'
        f'<origin xyz="0 0 0.01"/><axis xyz="0 {k % 2} {(k + 1) % 2}"/>'
        '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>'
        for k, (a, b) in enumerate(zip(parents, children)))
    return text[:j.start()] + first + run + text[j.end():]


def _colliding_name(text: str, rng: random.Random) -> str:
    """A joint renamed like another element's key or a diagnostics key: ``base/rz``,
    ``<another joint>/tx``, ``lambda_min``, ``dlambda/<another joint>``."""
    names = re.findall(r'<joint\s+name="([^"]*)"', text)
    if len(names) < 2:
        return text
    victim, other = rng.sample(names, 2)
    new = rng.choice(["base/rz", f"{other}/tx", f"{other}/rz", "lambda_min",
                      f"dlambda/{other}", "certified_scale"])
    return text.replace(f'<joint name="{victim}"', f'<joint name="{new}"', 1)


MUTATORS = (("number", _numbers, True), ("in_range", _in_range_numbers, True),
            ("axis", _axis, True), ("structure", _structure, False), ("bytes", _bytes, False),
            ("long_chain", _long_chain, False), ("name", _colliding_name, False))


def urdf_cases(bases: list[tuple[str, str, str, str]], count: int, seed: int) -> Iterator[UrdfCase]:
    """``count`` mutants of the ``bases`` [(name, text, base, tip)], round robin."""
    rng = random.Random(seed)
    for k in range(count):
        name, text, base, tip = bases[k % len(bases)]
        kind, fn, numeric = MUTATORS[rng.randrange(len(MUTATORS))]
        mutated = text
        for _ in range(rng.choice([1, 1, 1, 2, 3])):
            mutated = fn(mutated, rng)
        yield UrdfCase(f"{name}/{kind}#{k}", mutated, base, tip, numeric)


def check_urdf(case: UrdfCase, tally: Tally, rng: np.random.Generator,
               pinocchio: bool = False) -> None:
    from singularity_monitor.core.chain import MAX_CHAIN_JOINTS
    from singularity_monitor.core.margins import MarginModel
    from singularity_monitor.core.urdf import load_urdf
    from singularity_monitor.errors import KinematicsError, ModelError, UrdfError

    kind = case.name.split("/")[1].split("#")[0]
    try:
        chain = load_urdf(case.text).chain(case.base, case.tip)
    except (UrdfError, ModelError) as exc:  # ModelError: a chain over the joint limit
        msg = str(exc)
        if not msg or "\n" in msg:
            tally.violate(case.name, f"UrdfError message is not one line: {msg!r}")
        tally.count(f"urdf/{kind}", "refused")
        return
    except Exception as exc:  # noqa: BLE001 - the promise: UrdfError only
        tally.violate(case.name, f"{type(exc).__name__} escaped the loader: {exc}")
        tally.count(f"urdf/{kind}", "crashed")
        return
    if chain.n > MAX_CHAIN_JOINTS:
        tally.violate(case.name, f"accepted a chain of {chain.n} joints")
    if not (np.isfinite(chain.twists).all() and np.isfinite(chain.frames).all()):
        tally.violate(case.name, "accepted chain with non-finite twists or frames")
    omega = chain.twists[:, 3:]
    nu = chain.twists[:, :3]
    norms = np.where(chain.is_prismatic, np.linalg.norm(nu, axis=1), np.linalg.norm(omega, axis=1))
    if not np.allclose(norms, 1.0, atol=1e-12):
        tally.violate(case.name, f"joint axes are not unit vectors: {norms}")
    lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
    a, b = np.clip(lo, -1e3, 1e3), np.clip(hi, -1e3, 1e3)
    q = rng.uniform(np.minimum(a, b), np.maximum(a, b))
    try:
        model = MarginModel(chain)
    except ModelError as exc:  # e.g. a joint named like a virtual joint: one line
        if not str(exc) or "\n" in str(exc):
            tally.violate(case.name, f"ModelError message is not one line: {exc}")
        tally.count(f"urdf/{kind}", "model refused")
        return
    except Exception as exc:  # noqa: BLE001
        tally.violate(case.name, f"{type(exc).__name__} from the model: {exc}")
        return
    names = [c.name for c in model.columns]
    keys = [e.key for e in model.elements]
    if len(set(names)) != len(names) or len(set(keys)) != len(keys):
        tally.violate(case.name, "an output column or element key appears twice")
    try:
        res = model.evaluate(q)
    except KinematicsError:
        tally.count(f"urdf/{kind}", "accepted, kernel refused")
        return
    except Exception as exc:  # noqa: BLE001
        tally.violate(case.name, f"{type(exc).__name__} from the margins: {exc}")
        return
    if not math.isfinite(res.lambda_min):
        tally.violate(case.name, f"non-finite lambda_min {res.lambda_min}")
    tally.count(f"urdf/{kind}", "accepted")
    if pinocchio and case.numeric:
        lam = pinocchio_lambda_min(case, chain, q)
        if lam is None:
            return
        scale = max(1.0, float(np.max(res.eigenvalues)))
        if abs(lam - res.lambda_min) > 1e-9 * scale:
            tally.violate(case.name, f"lambda_min {res.lambda_min!r} but Pinocchio says {lam!r}")
        tally.count("urdf/pinocchio", "compared")


def normalized_axes(text: str) -> str:
    """``text`` with every <axis xyz> replaced by its unit vector, computed in 60-digit decimal
    arithmetic (exact for 1e-320 or 1e308 components, which a double norm is not): the URDF
    Pinocchio is given, so its parser sees only well-scaled axes."""
    from decimal import Decimal, InvalidOperation, localcontext

    def unit(m: re.Match) -> str:
        try:
            with localcontext() as ctx:
                ctx.prec = 60
                # the doubles the text parses to (a subnormal like 4e-321 is only ~3 digits
                # exact as a double: that is the input), normalised exactly
                v = [Decimal(float(x)) for x in m.group(1).split()]
                n = sum(x * x for x in v).sqrt()
                if len(v) != 3 or n == 0:
                    return m.group(0)
                return '<axis xyz="' + " ".join(repr(float(x / n)) for x in v) + '"'
        except (InvalidOperation, ValueError, OverflowError):
            return m.group(0)

    return re.sub(r'<axis xyz="([^"]*)"', unit, text)


def pinocchio_lambda_min(case: UrdfCase, chain, q) -> float | None:
    """Pinocchio's lambda_min of the mutated URDF (axes normalised exactly first), or None
    when Pinocchio refuses it."""
    from robots import PinArm, pin_lambda_min

    try:
        arm = PinArm(normalized_axes(case.text), case.base, case.tip, chain.names)
    except Exception:  # noqa: BLE001 - Pinocchio's parser refused: nothing to compare
        return None
    return pin_lambda_min(arm, q, "spatial", [0, 1, 2, 3, 4, 5])


# ----------------------------------------------------------------------------------------------
# bags


@dataclass
class Intact:
    """The intact file and what the mcap library reads from it."""
    data: bytes
    chunks: list        # ChunkIndex records by offset
    messages: dict      # chunk offset -> [(topic, log_time, data)]
    summary_start: int
    all_messages: list  # sorted by log time
    topics: dict        # channel id -> topic
    records: list       # (offset, opcode, length) of every record after the magic

    @staticmethod
    def of(path: Path) -> Intact:
        from mcap.reader import make_reader

        data = path.read_bytes()
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        msgs = {ci.chunk_start_offset: read_chunk(data, ci, topics) for ci in chunks}
        footer = len(data) - 8 - 29
        (summary_start,) = struct.unpack_from("<Q", data, footer + 9)
        records, pos = [], 8
        while pos + 9 <= len(data) - 8:
            op, ln = struct.unpack_from("<BQ", data, pos)
            records.append((pos, op, ln))
            pos += 9 + ln
        every = sorted((m for ms in msgs.values() for m in ms), key=lambda m: m[1])
        return Intact(data, chunks, msgs, summary_start, every, topics, records)


def read_chunk(data: bytes, ci, topics: dict) -> list | None:
    """The messages of the chunk at ``ci``'s extent in ``data``, or None when it cannot be
    read: the record body parsed by the mcap library, the data decompressed incrementally
    (so a damaged size field cannot make it allocate terabytes, as mcap's own helper does),
    its CRC-32 checked with zlib, its records split by the mcap library."""
    import zlib

    import zstandard
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    raw = data[ci.chunk_start_offset + 9:ci.chunk_start_offset + ci.chunk_length]
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(raw)))
        if chunk.compression == "zstd":
            plain = zstandard.ZstdDecompressor().decompressobj().decompress(chunk.data)
        elif chunk.compression == "":
            plain = chunk.data
        else:
            return None
        if not chunk.uncompressed_crc or zlib.crc32(plain) != chunk.uncompressed_crc:
            return None
        flat = Chunk(compression="", data=plain, message_start_time=0, message_end_time=0,
                     uncompressed_crc=0, uncompressed_size=len(plain))
        return [(topics.get(m.channel_id, "?"), m.log_time, bytes(m.data))
                for m in breakup_chunk(flat) if isinstance(m, Message)]
    except Exception:  # noqa: BLE001 - unreadable: the oracle's "lost"
        return None


@dataclass
class BagCase:
    name: str
    data: bytes


def bag_cases(intact: Intact, count: int, seed: int) -> Iterator[BagCase]:
    """Truncations at and around every chunk boundary, then ``count`` random bit flips,
    opcode and length corruptions (round robin)."""
    data = intact.data
    cuts = set()
    for ci in intact.chunks:
        a, b = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        cuts |= {a, a + 1, a + 9, a + 40, b - 1, b, b + 1}
    cuts |= {1, 7, 8, 9, intact.summary_start, len(data) - 1}
    for cut in sorted(c for c in cuts if 0 < c < len(data)):
        yield BagCase(f"truncate@{cut}", data[:cut])
    rng = random.Random(seed)
    for k in range(count):
        d = bytearray(data)
        kind = k % 3
        if kind == 0:
            pos = rng.randrange(8, len(d))
            bit = rng.randrange(8)
            d[pos] ^= 1 << bit
            name = f"flip@{pos}.{bit}"
        elif kind == 1:
            pos, op, _ln = rng.choice(intact.records)
            new = rng.choice([0x00, 0x46, 0x7F, 0x80, 0xFF, 0x01, 0x05, 0x06, 0x0F,
                              op ^ (1 << rng.randrange(8))])
            d[pos] = new
            name = f"opcode@{pos}:{op:#x}->{new:#x}"
        else:
            pos, op, ln = rng.choice(intact.records)
            new = rng.choice([0, 1, ln - 1, ln + 1, ln ^ (1 << rng.randrange(40)), 2**63 - 1,
                              2**64 - 1, len(d), ln * 2])
            d[pos + 1:pos + 9] = struct.pack("<Q", new % 2**64)
            name = f"length@{pos}:{ln}->{new}"
        yield BagCase(name, bytes(d))


def expected_by_index(intact: Intact, damaged: bytes) -> tuple[list, set] | None:
    """When the damaged file's summary is intact (same size, same bytes from the summary on,
    which the reader checks by CRC): (the messages the mcap library reads from the damaged
    bytes at every indexed chunk's extent, the offsets of the chunks it cannot read); else
    None."""
    if len(damaged) != len(intact.data):
        return None
    s = intact.summary_start
    if damaged[s:] != intact.data[s:]:
        return None
    msgs, lost = [], set()
    for ci in intact.chunks:
        a, b = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        got = intact.messages[a] if damaged[a:b] == intact.data[a:b] else \
            read_chunk(damaged, ci, intact.topics)
        if got is None:
            lost.add(a)
        else:
            msgs += got
    return sorted(msgs, key=lambda m: m[1]), lost


def first_damage(intact: Intact, damaged: bytes) -> int:
    n = min(len(intact.data), len(damaged))
    for k in range(n):
        if intact.data[k] != damaged[k]:
            return k
    return n


def read_bag(path: Path):
    """(messages [(topic, log_time, data)] sorted by log time, report) with BagReader."""
    from singularity_monitor.data.bag import BagReader

    r = BagReader(path)
    out = []
    for batch in r.batches():
        for i in range(len(batch)):
            out.append((batch.entries[batch.topic[i]][0], int(batch.log_time[i]), batch.data(i)))
    return sorted(out, key=lambda m: m[1]), r.report


def check_bag(case: BagCase, intact: Intact, work: Path, tally: Tally,
              timeout: float = 30.0) -> tuple[list, object] | None:
    """The reader's promises on one damaged file (module doc); returns (the messages read,
    the read report), or None when the file was refused at open."""
    from singularity_monitor.errors import BagError

    kind = case.name.split("@")[0]
    path = work / "case.mcap"
    path.write_bytes(case.data)
    done, value = run_with_timeout(lambda: read_bag(path), timeout)
    if not done:
        tally.violate(case.name, f"reading did not finish within {timeout} s")
        return None
    if isinstance(value, BagError):
        if "\n" in str(value):
            tally.violate(case.name, "BagError message is not one line")
        tally.count(f"bag/{kind}", "refused at open")
        return None
    if isinstance(value, BaseException):
        tally.violate(case.name, f"{type(value).__name__} escaped the reader: {value}")
        return None
    got, report = value
    intact_set = set(intact.all_messages)
    wrong = [m for m in got if m not in intact_set]
    if wrong:
        tally.violate(case.name, f"{len(wrong)} messages read that the intact file does not "
                                 f"hold (first: {wrong[0][:2]})")
    if len(set(got)) != len(got):
        tally.violate(case.name, "a message was read twice")
    by_index = expected_by_index(intact, case.data)
    if by_index is not None:
        want, lost = by_index
        if got != want:
            tally.violate(case.name, f"{len(got)} messages read, the mcap library reads "
                                     f"{len(want)} from the intact summary's chunks")
        reported = {d["offset"] for d in report.damaged}
        if reported != lost:
            tally.violate(case.name, f"damaged chunks reported {sorted(reported)}, "
                                     f"unreadable {sorted(lost)}")
        outcome = "read by the index" + (", chunks reported" if lost else "")
    else:
        first = first_damage(intact, case.data)
        before = [m for ci in intact.chunks if ci.chunk_start_offset + ci.chunk_length <= first
                  for m in intact.messages[ci.chunk_start_offset]]
        missing = set(before) - set(got)
        if missing:
            tally.violate(case.name, f"{len(missing)} messages of chunks before the first "
                                     f"damaged byte ({first}) were not read")
        outcome = "read linearly"
    if len(got) < len(intact.all_messages) and report.complete and not report.skipped_records:
        tally.violate(case.name, f"{len(intact.all_messages) - len(got)} messages missing but "
                                 "the report says complete")
    tally.count(f"bag/{kind}", outcome)
    return got, report


def check_replay(case: BagCase, read: tuple | None, work: Path, reference: dict,
                 tally: Tally, timeout: float = 120.0) -> None:
    """The replay command (with --strict) on the damaged bag, in-process: exit 0 for a
    complete read, 1 for an incomplete one, or 2 with one line; no traceback; the ticks are
    exactly the /joint_states messages the reader read, each with the intact bag's numbers
    (``reference``: margins.csv rows of the intact bag by log time, without the time
    column). ``read``: what :func:`check_bag` returned."""
    got, report = read if read is not None else (None, None)
    import contextlib
    import csv

    from singularity_monitor.commands.main import main

    bag = work / "bag"
    if bag.exists():
        for p in bag.iterdir():
            p.unlink()
    else:
        bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(case.data)
    out = work / "out"
    err = io.StringIO()

    def run():
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            return main(["replay", str(bag), "--out", str(out), "--no-plots", "--strict",
                         "--csv"])

    done, code = run_with_timeout(run, timeout)
    if not done:
        tally.violate(case.name, f"replay did not finish within {timeout} s")
        return
    if isinstance(code, BaseException):
        tally.violate(case.name, f"{type(code).__name__} escaped replay: {code}")
        return
    text = err.getvalue()
    if "Traceback" in text:
        tally.violate(case.name, "a traceback on stderr")
    if code == 2:
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if len(lines) != 1:
            tally.violate(case.name, f"exit 2 with {len(lines)} lines on stderr")
        tally.count("replay", "exit 2")
        return
    if code not in (0, 1):
        tally.violate(case.name, f"exit {code}")
        return
    if report is not None and code != (0 if report.complete else 1):
        tally.violate(case.name, f"--strict exit {code} for a read that was "
                                 f"{'complete' if report.complete else 'incomplete'}")
    with open(out / "margins.csv", newline="") as f:
        rows = {int(r["log_time_ns"]): r for r in csv.DictReader(f)}
    js = [m for m in (got or []) if m[0] == "/joint_states"]
    if len(rows) != len(js) or set(rows) != {m[1] for m in js}:
        tally.violate(case.name, f"replay made {len(rows)} ticks, the reader read "
                                 f"{len(js)} /joint_states messages")
    for lt, r in rows.items():
        ref = reference.get(lt)
        if ref is None or {k: v for k, v in r.items() if k != "t"} != ref:
            tally.violate(case.name, f"tick at log time {lt} differs from the intact bag's")
            break
    tally.count("replay", f"exit {code}")


def reference_rows(bag_dir: Path, work: Path) -> dict:
    """margins.csv rows (without t) of the intact bag, by log time."""
    import contextlib
    import csv

    from singularity_monitor.commands.main import main

    out = work / "ref_out"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["replay", str(bag_dir), "--out", str(out), "--no-plots", "--csv"]) == 0
    with open(out / "margins.csv", newline="") as f:
        return {int(r["log_time_ns"]): {k: v for k, v in r.items() if k != "t"}
                for r in csv.DictReader(f)}


def small_bag(path: Path, messages: int = 300, chunk_size: int = 4096) -> None:
    """A small recorded bag for the bulk of the bag cases (many chunks, fast to read): the
    reference bag's robot_description and the first ``messages`` joint_states."""
    from singularity_monitor.data.bag import BagReader, BagWriter

    ref = Path(__file__).resolve().parents[1] / "bags" / "reference"
    msgs = list(BagReader(ref).messages(topics=["/robot_description", "/joint_states"]))
    js = [m for m in msgs if m[0] == "/joint_states"][:messages]
    rd = [m for m in msgs if m[0] == "/robot_description"]
    with BagWriter(path, chunk_size=chunk_size) as w:
        w.add_topic("/robot_description", "std_msgs/msg/String")
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for topic, _t, log, data in sorted(rd + js, key=lambda m: m[2]):
            w.write(topic, data, log)


# ----------------------------------------------------------------------------------------------
# fleet manifests (issue 16): what resume does with a bag's output that was tampered with

#: values put in place of a manifest entry
HOSTILE_VALUES = ["../../etc/passwd", "/etc/passwd", "part-00000.parquet/../../x", "", None,
                  -1, 0, 1e308, 2 ** 70, [], {}, "x" * 100_000, True, "part-99999.parquet"]


@dataclass
class ManifestCase:
    name: str
    apply: Callable[[Path, Path, Path], None]  # (manifest, part dir, bag dir)


def _json_paths(value, prefix=()) -> list[tuple]:
    """Every key path of a JSON value (lists by index), leaves and containers."""
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _json_paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value[:3]):
            out += _json_paths(v, prefix + (i,))
    return out


def _set_path(doc, path: tuple, value):
    if not path:
        return value
    target = doc
    for k in path[:-1]:
        target = target[k]
    target[path[-1]] = value
    return doc


def manifest_cases(manifest: dict, count: int, seed: int) -> Iterator[ManifestCase]:
    """Hostile edits of a finished bag's output (``manifest``: its manifest.json): every entry
    (``parts[0].name``, ``row.lambda_min``, a histogram bin ...) set to a hostile value, the
    manifest cut short or replaced by a FIFO, a directory, a link to a file elsewhere; a part
    or summary.json truncated, a byte flipped, a part removed or added."""
    import json
    import os

    rng = random.Random(seed)
    paths = [p for p in _json_paths(manifest) if p]

    def edit(path, value):
        def apply(m: Path, _parts: Path, _bag: Path) -> None:
            doc = json.loads(m.read_text())
            m.write_text(json.dumps(_set_path(doc, path, value)))
        return apply

    def cut(m: Path, _p: Path, _b: Path) -> None:
        data = m.read_bytes()
        m.write_bytes(data[:rng.randrange(len(data))])

    def fifo(m: Path, _p: Path, _b: Path) -> None:
        m.unlink()
        os.mkfifo(m)

    def directory(m: Path, _p: Path, _b: Path) -> None:
        m.unlink()
        m.mkdir()

    def link(m: Path, _p: Path, _b: Path) -> None:
        m.unlink()
        m.symlink_to("/etc/passwd")

    def damage(which: str, how: str):
        def apply(_m: Path, parts: Path, bag: Path) -> None:
            f = parts / "part-00000.parquet" if which == "part" else bag / "summary.json"
            data = bytearray(f.read_bytes())
            if how == "truncate":
                f.write_bytes(bytes(data[:rng.randrange(len(data))]))
            elif how == "flip":
                i = rng.randrange(len(data))
                data[i] ^= 1 << rng.randrange(8)
                f.write_bytes(bytes(data))
            elif how == "remove":
                f.unlink()
            else:  # an extra part the manifest does not list, and it listed
                (parts / "part-00001.parquet").write_bytes(bytes(data))
        return apply

    fixed = [ManifestCase("manifest cut short", cut), ManifestCase("manifest is a FIFO", fifo),
             ManifestCase("manifest is a directory", directory),
             ManifestCase("manifest links elsewhere", link)]
    fixed += [ManifestCase(f"{w} {h}", damage(w, h)) for w in ("part", "summary")
              for h in ("truncate", "flip", "remove")]
    fixed.append(ManifestCase("extra part", damage("part", "extra")))
    for k in range(count):
        if k < len(fixed):
            yield fixed[k]
            continue
        path = rng.choice(paths)
        value = rng.choice(HOSTILE_VALUES)
        yield ManifestCase(f"{'.'.join(map(str, path))} = {str(value)[:40]!r}",
                           edit(path, value))


def check_manifest(case: ManifestCase, current: Callable[[], dict | None], truth: dict,
                   tally: Tally, timeout: float = 120.0) -> None:
    """The promise on a tampered output: resume (``current()``, the bag's
    :func:`~singularity_monitor.offline.fleet.resume.read_current`) returns at once either None
    (the bag is computed again) or the true row and histogram (``truth``: ``row``,
    ``lambda_histogram`` of the untouched output), or refuses a link with OutputRefused; never
    anything else, never a hang."""
    from singularity_monitor.data.outdir import OutputRefused

    finished, got = run_with_timeout(current, timeout)
    if not finished:
        tally.violate(case.name, "resume hung")
        return
    if isinstance(got, OutputRefused):
        tally.count("manifest", "link refused")
        return
    if isinstance(got, BaseException):  # the promise: nothing else
        tally.violate(case.name, f"raised {type(got).__name__}: {got}")
        return
    if got is None:
        tally.count("manifest", "recomputed")
        return
    if got.get("row") != truth["row"] or got.get("lambda_histogram") != truth["lambda_histogram"]:
        tally.violate(case.name, "served a row or histogram that is not the parts' own")
        return
    tally.count("manifest", "current (harmless edit)")
