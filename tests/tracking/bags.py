"""Test helpers: rewrite a recording with one topic's log order shuffled or a topic dropped (rosbags, raw)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def rewrite(src: Path, dst: Path, *, drop: tuple[str, ...] = (), shuffle: str | None = None, seed: int = 0) -> Path:
    """Copy the ROS 2 bag ``src`` to ``dst`` without the topics ``drop``; the messages of topic ``shuffle`` keep
    their header stamps but are logged in a random order (their log times permuted)."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(src) as reader:
        rows = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
    times = [i for i, r in enumerate(rows) if r[0] == shuffle]
    if shuffle is not None:
        perm = np.random.default_rng(seed).permutation(len(times))
        while np.all(perm == np.arange(len(times))):
            perm = np.random.default_rng(seed := seed + 1).permutation(len(times))
        stamps = [rows[i][2] for i in times]
        for i, j in zip(times, perm):
            rows[i] = (*rows[i][:2], stamps[j], rows[i][3])
    rows.sort(key=lambda r: r[2])
    with Writer(dst, version=9) as writer:
        conns = {}
        for topic, msgtype, t, raw in rows:
            if topic in drop:
                continue
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, raw)
    return dst
