"""One streaming pass over a bag's joint_states: the model, blocks of ticks, what was skipped.

ROS-free. :class:`BagSource` opens the bag (:class:`~singularity_monitor.data.bag.BagReader`),
takes the URDF from the first recorded ``robot_description`` unless the caller brings one,
decodes joint_states in compiled batches
(:class:`~singularity_monitor.data.joint_state_cdr.BatchDecoder`) and merges them by name
(:class:`~singularity_monitor.data.joint_state_merge.JointStateMerger`, the implementation the
live monitor uses one message at a time) into :class:`Block` s of complete configurations.
Malformed messages, messages with a non-finite chain-joint position and messages naming no
chain joint are skipped (not merged) and counted.

A source can also read one range of the bag's MCAP chunks (``chunk_range``, cut at a clean
boundary: :func:`~singularity_monitor.data.bag.clean_boundaries`) starting from the merged
configuration known there (``start_state``, see :func:`state_before`), with the URDF text found
beforehand (``urdf_text``): consecutive ranges then give, back to back, the blocks of ticks of
the whole bag, and their :class:`SourceFacts` merge into the whole bag's (the fleet's split).
"""
from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from singularity_monitor.core.margins import MarginModel
from singularity_monitor.data import run_config
from singularity_monitor.data.bag import BagError, BagReader
from singularity_monitor.data.joint_state_cdr import (
    DECODE_ERRORS,
    BatchDecoder,
    Decoded,
    NameCache,
    decode,
)
from singularity_monitor.data.joint_state_merge import TICK, JointStateMerger, Skipped
from singularity_monitor.data.loss import read_sidecar
from singularity_monitor.errors import ReplayError
from singularity_monitor.offline.progress import Progress

__all__ = ["BLOCK", "Block", "BagSource", "JOINT_STATE_TYPE", "ModelFactory", "SourceFacts",
           "damage_notes", "read_report", "robot_description_text", "state_before",
           "time_base"]

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
STRING_TYPE = "std_msgs/msg/String"
BLOCK = 32768  # ticks per evaluate_batch / output block
MAX_PENDING = 200_000  # joint_states held back while waiting for a later robot_description
#: distinct joint-name lists remembered (decoder keys, merger maps) before they are forgotten
#: and learnt again: a real bag has a few; a hostile one a new list per message, which would
#: otherwise grow both without bound (and rebuild the decoder's keys per batch). Checked before
#: each decode of a batch range, so at most this plus one batch's (or MAX_PENDING's) lists are
#: held.
NAME_LISTS_MAX = 4096

#: (recorded URDF text or None, recorded monitor configuration or None) -> MarginModel
ModelFactory = Callable[[str | None, dict | None], MarginModel]
_U32 = struct.Struct("<I")


@dataclass
class Block:
    log_ns: np.ndarray   # (T,) int64
    stamp_ns: np.ndarray  # (T,) int64
    q: np.ndarray        # (T, n)


@dataclass
class BagSource:
    """One pass over a bag: the model, the blocks of ticks and what was skipped."""

    bag: Path
    model_factory: ModelFactory
    urdf_given: bool
    joint_states_topic: str | None = None
    block: int = BLOCK
    progress: bool = False
    model: MarginModel | None = None
    urdf_source: str = ""
    skipped: Skipped = field(default_factory=Skipped)
    messages: int = 0
    notes: list = field(default_factory=list)
    report: object = None
    topic: str = ""
    merger: JointStateMerger | None = None
    chunk_range: tuple[int, int] | None = None  # read only these chunks (see module doc)
    urdf_text: str | None = None  # the recorded URDF, when found beforehand
    start_state: dict | None = None  # chain joints known before the range, by name

    def open(self) -> BagReader:
        try:
            reader = BagReader(self.bag)
            topics = reader.topics()
        except BagError as exc:
            raise ReplayError(str(exc)) from None
        js = [t for t, ty in topics.items() if ty == JOINT_STATE_TYPE]
        if self.joint_states_topic:
            want = self.joint_states_topic if self.joint_states_topic.startswith("/") \
                else "/" + self.joint_states_topic
            if want not in topics:
                raise ReplayError(f"{self.bag}: no topic {want} in the bag (JointState topics: "
                                  f"{', '.join(js) or 'none'})")
            self.topic = want
        elif "/joint_states" in js:
            self.topic = "/joint_states"
        elif len(js) == 1:
            self.topic = js[0]
        elif not js:
            raise ReplayError(f"{self.bag}: no sensor_msgs/msg/JointState topic in the bag "
                              f"(topics: {', '.join(sorted(topics)) or 'none'})")
        else:
            raise ReplayError(f"{self.bag}: several JointState topics ({', '.join(js)}): "
                              "choose one with --joint-states")
        self.recorded_config = self._recorded_config(topics)
        self.rd_topics = {t for t, ty in topics.items()
                          if ty == STRING_TYPE and t.rsplit("/", 1)[-1] == "robot_description"}
        if not self.urdf_given and not self.rd_topics:
            raise ReplayError(f"{self.bag}: no robot_description in the bag: pass --urdf")
        counts, self.expected_source = reader.expected_counts()
        self.expected = counts.get(self.topic) if counts else None
        self.recorder_loss = recorder_loss(self.bag, self.topic)
        return reader

    def _recorded_config(self, topics: dict[str, str]) -> dict | None:
        """The monitor's configuration recorded in the bag (its latched ``~/config``), if any:
        the default node's first, else the first one found."""
        candidates = sorted((t for t, ty in topics.items()
                             if ty == STRING_TYPE and t.rsplit("/", 1)[-1] == "config"),
                            key=lambda t: (t != "/singularity_monitor/config", t))
        for topic in candidates:
            for _t, _ty, _log, data in BagReader(self.bag).messages(topics=[topic]):
                doc, ignored = run_config.parse_checked(
                    _string_data(data, self.bag, f"{topic} message"))
                if doc is not None:
                    self.notes.append(f"settings not given on the command line are the "
                                      f"monitor's, recorded on {topic}")
                    self.notes.extend(f"{topic}: {why}" for why in ignored)
                    return doc
                break
        return None

    def _set_model(self, urdf_text: str | None) -> None:
        # the factory raises the package's own errors (one line) for what it cannot build
        self.model = self.model_factory(urdf_text, self.recorded_config)
        self.merger = JointStateMerger(list(self.model.chain.names), self.cache)
        if self.start_state:
            self.merger.seed(self.start_state)

    def blocks(self) -> Iterator[Block]:
        reader = self.open()
        self.cache = NameCache()
        decoder = self._decoder = BatchDecoder(self.cache)
        if self.urdf_given:
            self._set_model(None)
        elif self.urdf_text is not None:
            self._set_model(self.urdf_text)
        pending: list[tuple[int, bytes]] = []
        self._parts: list[Decoded] = []
        self._held = 0  # messages in self._parts
        bar = Progress(self.expected) if self.progress else None
        rd_seen = False
        wanted = [self.topic] + sorted(getattr(self, "rd_topics", ()))
        try:
            batches = reader.batches(topics=wanted) if self.chunk_range is None else \
                reader.chunk_batches(*self.chunk_range, topics=wanted)
            for batch in batches:
                js = [k for k, e in enumerate(batch.entries) if e[0] == self.topic]
                others = np.flatnonzero(~np.isin(batch.topic, js)).tolist()
                start = 0
                for end in others + [len(batch)]:
                    a = start
                    while a < end:  # joint_states batch[a:end]
                        if self.model is None:
                            take = min(end - a, MAX_PENDING + 1 - len(pending))
                            pending += [(int(batch.log_time[k]), batch.data(k))
                                        for k in range(a, a + take)]
                            self.messages += take
                            a += take
                            if len(pending) > MAX_PENDING:
                                urdf = _first_robot_description(self.bag, self.rd_topics)
                                if urdf is None:
                                    raise ReplayError(f"{self.bag}: no robot_description "
                                                      "message in the bag: pass --urdf")
                                self._set_model(urdf)
                                self.urdf_source = "robot_description (recorded)"
                                rd_seen = True
                                self._push(pending)
                            continue
                        if len(self.cache) > NAME_LISTS_MAX:
                            self._forget_names()
                        yield from self._feed(decoder.decode(batch, a, end), bar)
                        a = end
                    if end < len(batch) and not rd_seen:  # a robot_description message
                        rd_seen = True
                        if self.model is None:
                            self._set_model(_string_data(batch.data(end), self.bag))
                            self.urdf_source = f"{batch.entries[batch.topic[end]][0]} (recorded)"
                            self._push(pending)
                    start = end + 1
            if self.model is None:
                if pending:
                    raise ReplayError(f"{self.bag}: no robot_description message in the bag: "
                                      "pass --urdf")
                raise ReplayError(f"{self.bag}: no {self.topic} messages in the bag")
            if self._held:
                yield self._flush()
        except BagError as exc:
            raise ReplayError(str(exc)) from None
        finally:
            if bar:
                bar.done(self.messages)
        self.report = reader.report if self.chunk_range is None else None
        if self.report is not None and self.expected_source == "metadata.yaml" \
                and self.expected is not None:
            self.report.notes.append(f"the {self.expected} {self.topic} messages expected are "
                                     "metadata.yaml's claim (no MCAP summary to check it)")
        if self.messages == 0 and self.chunk_range is None:
            raise ReplayError(f"{self.bag}: no {self.topic} messages in the bag")

    def _forget_names(self) -> None:
        """Start a fresh name cache (decoder and merger) that holds only the lists the held
        messages (``_parts``, not merged yet: the only ids outstanding between two decodes)
        refer to, their ids renumbered; the others are learnt again when they recur."""
        old, new = self.cache, NameCache()
        for p in self._parts:
            ok = p.lid >= 0
            if ok.any():
                used, inverse = np.unique(p.lid[ok], return_inverse=True)
                fresh = np.array([new.add(old.names[i]) for i in used.tolist()], dtype=np.int64)
                lid = p.lid.copy()
                lid[ok] = fresh[inverse]
                p.lid = lid
        self.cache = new
        self._decoder.use_cache(new)
        if self.merger is not None:
            self.merger.use_cache(new)

    def _push(self, pending: list) -> None:
        """Held-back messages (already counted) join the next block."""
        logs, stamps, lids, raws = [], [], [], []
        for log_ns, data in pending:
            try:
                lid, stamp, raw = decode(data, self.cache)
            except DECODE_ERRORS:
                lid, stamp, raw = -1, 0, b""
            logs.append(log_ns)
            stamps.append(stamp)
            lids.append(lid)
            raws.append(raw)
        pending.clear()
        if lids:
            self._parts.append(Decoded.of(logs, stamps, lids, raws))
            self._held += len(lids)

    def _feed(self, part: Decoded, bar) -> Iterator[Block]:
        """Counts the messages of ``part`` and yields a block each time ``self.block`` are held
        (a block is never empty: after held-back messages it takes one more message)."""
        while len(part):
            take = min(max(self.block - self._held, 1), len(part))
            head, part = part.split(take) if take < len(part) else (part, part.split(take)[1])
            self._parts.append(head)
            self._held += take
            self.messages += take
            if self._held >= self.block:
                yield self._flush()
                if bar:
                    bar.update(self.messages)

    def _flush(self) -> Block:
        part = Decoded.join(self._parts)
        self._parts, self._held = [], 0
        assert self.merger is not None, "parts are held only once the model (and merger) exist"
        q, status = self.merger.merge_arrays(part.lid, part.count, part.flat)
        self.skipped.add(status)
        tick = status == TICK
        return Block(part.log[tick], part.stamp[tick], q)

    def facts(self) -> SourceFacts:
        """What this pass saw besides the ticks (mergeable across the ranges of a bag)."""
        return SourceFacts(str(self.bag), self.topic, self.urdf_source, self.messages,
                           Skipped(**vars(self.skipped)),
                           set(self.merger.seen) if self.merger else set(),
                           set(self.merger.extra) if self.merger else set(),
                           self.report, getattr(self, "expected", None), list(self.notes),
                           getattr(self, "recorder_loss", None))

    def skipped_summary(self) -> dict[str, int]:
        """Messages that made no tick, by reason (summary.json's ``skipped``)."""
        return self.facts().skipped_summary()

    def check_ticks(self, ticks: int) -> None:
        """ReplayError when no tick came out (after :meth:`blocks`, which sets the model)."""
        assert self.model is not None, "blocks() raises ReplayError when the bag gives no model"
        self.facts().check_ticks(self.model, ticks)


@dataclass
class SourceFacts:
    """What a pass over a bag (or over consecutive ranges of it, :meth:`merge`) saw besides
    the ticks: messages, skipped ones, joint names, the read report."""

    bag: str
    topic: str
    urdf_source: str
    messages: int
    skipped: Skipped
    seen: set
    extra: set
    report: object = None  # ReadReport of a whole-bag pass
    expected: int | None = None  # joint_states messages listed in metadata.yaml
    notes: list = field(default_factory=list)
    #: what ``record`` counted lost before the bag on the topic (its loss.json), or None
    recorder_loss: int | None = None

    def merge(self, later: SourceFacts) -> None:
        """Fold in the facts of the range right after this one."""
        self.messages += later.messages
        for k, v in vars(later.skipped).items():
            setattr(self.skipped, k, getattr(self.skipped, k) + v)
        self.seen |= later.seen
        self.extra |= later.extra
        self.notes += [n for n in later.notes if n not in self.notes]

    def skipped_summary(self) -> dict[str, int]:
        """Messages that made no tick, by reason (summary.json's ``skipped``)."""
        return {"nonfinite_ticks": self.skipped.nonfinite, "malformed": self.skipped.malformed,
                "before_complete": self.skipped.incomplete,
                "no_chain_joint": self.skipped.no_chain_joint}

    def check_ticks(self, model: MarginModel, ticks: int) -> None:
        """ReplayError with one line when no tick came out, saying why."""
        if ticks:
            return
        names = model.chain.names
        missing = [n for n in names if n not in self.seen]
        if not self.seen:
            extra = sorted(self.extra)[:8]
            raise ReplayError(f"{self.bag}: {self.topic} names none of the chain's joints "
                              f"({', '.join(names)}); the bag has: {', '.join(extra) or 'nothing'}"
                              " (wrong --urdf/--base/--tip?)")
        if missing:
            raise ReplayError(f"{self.bag}: {self.topic} never gives the chain joint(s) "
                              f"{', '.join(missing)}: no complete configuration")
        raise ReplayError(f"{self.bag}: no usable {self.topic} tick "
                          f"({self.skipped.nonfinite} non-finite, {self.skipped.malformed} "
                          "malformed messages)")


def recorder_loss(bag: Path, topic: str) -> int | None:
    """Messages of ``topic`` that ``record`` counted lost before the bag (publisher sequence
    gaps, :mod:`singularity_monitor.data.loss`), from the bag's ``loss.json``; None when the
    bag has none (not recorded by ``record``, or an older one)."""
    bag = Path(bag)
    doc = read_sidecar(bag if bag.is_dir() else bag.parent)
    entry = (doc or {}).get(topic)
    lost = entry.get("lost") if entry else None
    return int(lost) if isinstance(lost, int) and not isinstance(lost, bool) and lost >= 0 \
        else None


def state_before(bag: Path, model_factory: ModelFactory, urdf_given: bool,
                 urdf_text: str | None, topic: str | None, boundaries: list[int], start: int
                 ) -> dict:
    """The chain joints known (merged, by name) just before chunk ``start``, exactly as a pass
    from the beginning of the bag would have them: the chunk ranges between the clean
    ``boundaries`` before ``start`` are merged backwards, each from nothing, and a joint takes
    its value from the latest range that sets it; usually the last range already sets every
    joint and the walk stops there."""
    cuts = [0] + [b for b in boundaries if 0 < b < start] + [start]
    known: dict[str, float] = {}
    names = None
    for a, b in zip(cuts[-2::-1], cuts[:0:-1]):
        src = BagSource(bag, model_factory, urdf_given, topic, urdf_text=urdf_text,
                        chunk_range=(a, b))
        for _blk in src.blocks():
            pass
        assert src.model is not None and src.merger is not None, "set by blocks()"
        names = src.model.chain.names
        for name, value in src.merger.known_by_name().items():
            known.setdefault(name, value)
        if len(known) == len(names):
            break
    return known


def robot_description_text(data: bytes, bag) -> str:
    """The URDF text of a recorded robot_description (std_msgs/String CDR); ReplayError when
    it is not one."""
    return _string_data(data, bag)


def _string_data(data: bytes, bag: Path, what: str = "robot_description message") -> str:
    """std_msgs/String CDR -> text; ``what``: the message, as the error names it."""
    try:
        length = _U32.unpack_from(data, 4)[0]
        if data[1] != 1 or length == 0 or 8 + length > len(data):
            raise ValueError
        return data[8:7 + length].decode("utf-8")
    except (ValueError, struct.error, UnicodeDecodeError, IndexError):
        raise ReplayError(f"{bag}: {what} is not a valid std_msgs/String") from None


def _first_robot_description(bag: Path, topics) -> str | None:
    for _t, _ty, _log, data in BagReader(bag).messages(topics=sorted(topics)):
        return _string_data(data, bag)
    return None


def read_report(report) -> dict:
    """summary.json's ``read``: what the reading saw (:class:`~singularity_monitor.data.bag.
    ReadReport`): truncation, damaged and recovered chunks, messages the bag's summary
    promises but that could not be read, and remarks on metadata.yaml."""
    if report is None:
        return {"truncated": False}
    missing = max(int(report.bytes_total) - int(report.bytes_read_ok), 0)
    lost = report.missing
    return {"truncated": bool(report.truncated), "bytes_total": int(report.bytes_total),
            "bytes_read": int(report.bytes_read_ok), "bytes_missing": missing,
            "fraction_missing": (missing / report.bytes_total) if report.bytes_total else 0.0,
            "chunks_read": int(report.chunks), "error": report.error,
            "complete": bool(report.complete),
            "chunks_damaged": len(report.damaged), "damaged": list(report.damaged),
            "chunks_recovered": len(report.recovered), "recovered": list(report.recovered),
            "records_skipped": int(report.skipped_records),
            "messages_missing": None if lost is None else dict(lost),
            "read_notes": list(report.notes)}


def truncation_note(read: dict) -> str | None:
    """The one line about a truncated bag of a :func:`read_report` (None when it is not):
    summary.json's note and replay's and validate's warning on stderr."""
    if not read.get("truncated"):
        return None
    return (f"the bag is truncated: {read.get('bytes_missing', 0)} of "
            f"{read.get('bytes_total', 0)} bytes ({100 * read.get('fraction_missing', 0.0):.1f}%) "
            f"after the last complete chunk could not be read ({read.get('error')})")


def damage_notes(read: dict) -> list[str]:
    """One line per damaged or recovered chunk and per remark of a :func:`read_report`
    (truncation has its own note); printed on stderr and kept in summary.json's notes."""
    out = []
    for d in read.get("damaged", []):
        span = "" if d.get("start_ns") is None else \
            f", {(d['end_ns'] - d['start_ns']) * 1e-9:.3f} s of messages from log time " \
            f"{d['start_ns']} ns"
        out.append(f"damaged chunk not read: {d['file']} bytes {d['offset']}.."
                   f"{d['offset'] + d['length']}{span}: {d['error']}")
    lost = read.get("messages_missing") or {}
    if read.get("damaged") and lost:
        out.append("messages the bag's summary lists but that could not be read: "
                   + ", ".join(f"{t} {n}" for t, n in sorted(lost.items())))
    for r in read.get("recovered", []):
        out.append(f"recovered: {r['file']}: {r['why']}")
    if read.get("records_skipped"):
        out.append(f"{read['records_skipped']} record(s) with an unknown opcode skipped")
    out += list(read.get("read_notes", []))
    return out


def time_base(stamp_ns: np.ndarray) -> str:
    """The clock of a bag's ticks: ``"stamp_ns"`` (joint_states header.stamp: the robot's own
    time, and the simulated time of the demo, which runs faster than real time) when the first
    tick is stamped, else ``"log_ns"`` (receive time) for publishers that leave stamps at 0."""
    return "stamp_ns" if len(stamp_ns) and int(stamp_ns[0]) > 0 else "log_ns"
