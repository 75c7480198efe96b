"""Size limits a router enforces per key, before it routes a message (Zenoh's low-pass filter).

Every receiver already drops a payload over its subscription's cap unread (:class:`formation.node.Inbox`),
but a client still has to take the whole message off its socket first: a flood of 900 kB junk on
``robot/1/pose`` cost agent 1 about 20 MB of RSS per flood and its share of 2 loaded cores. With these
rules the router drops such a message as it comes in (ingress), so it never reaches a client, and counts
nothing: the receivers' own caps stay in place behind it (a peer-to-peer or foreign router link).

The limits are the receivers' caps (:mod:`formation.wire`), one per key pattern, over payload plus
attachment (bytes):

=================================  ===========================  ==========================================
key (``*`` = one chunk)            limit                        largest legitimate message
=================================  ===========================  ==========================================
``formation/*/robot/*/pose``       ``wire.DATA_MAX`` (1 kB)     a pose (~100 B)
``formation/*/robot/*/error``      ``wire.DATA_MAX``            an error or hold marker (~110 B)
``formation/*/robot/*/cmd``        ``wire.DATA_MAX``            a command (~200 B)
``formation/**``                   ``wire.STATS_MAX`` (8 MB)    a stats message with 200,000 samples
=================================  ===========================  ==========================================

Zenoh applies the smallest limit whose key expression includes the message's key; keys outside
``formation/**`` (the ROS 2 bridge's DDS topics) are not limited here.
"""
from __future__ import annotations

import json

from . import wire

#: (key expressions, limit in bytes), in the table's order
LIMITS = (
    (["formation/*/robot/*/pose", "formation/*/robot/*/error", "formation/*/robot/*/cmd"], wire.DATA_MAX),
    (["formation/**"], wire.STATS_MAX),
)


def rules(limits=LIMITS) -> list[dict]:
    """The ``low_pass_filter`` entries of a Zenoh config for ``limits``: every message kind, ingress."""
    return [{"id": f"formation-size-{n}", "flows": ["ingress"], "messages": ["put", "delete", "query", "reply"],
             "key_exprs": list(keys), "size_limit": int(limit)} for n, (keys, limit) in enumerate(limits)]


def apply(conf, limits=LIMITS):
    """Make the router of Zenoh config ``conf`` drop oversized messages on the fleet's keys."""
    conf.insert_json5("low_pass_filter", json.dumps(rules(limits)))
