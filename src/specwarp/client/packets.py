"""Interleaved hand-offs between the warp's stages: the fields of a warped node
(:class:`~specwarp.client.types.NewNode`) that one stage writes and a later one reads, stored as a
few 16-byte packets per pixel instead of one array per channel.

Dr.Jit's LLVM backend writes every kernel output with non-temporal stores; on an AVX2 Zen 3 CPU a
kernel writing more than about six full-size arrays falls off a cliff (720p: 4 outputs 0.5 ms, 7
outputs 5.3 ms, 16 outputs 12.4 ms; the same 16 values as four interleaved packets 2.7 ms). A
packet is also read back with one 16-byte load per lane (``dr.gather(m.Array4f, buf, idx)``)
instead of one vector gather per channel. Packing and unpacking only move bits: the images are
the same.

A packed node keeps ``NewNode.packets``, {``"name,name,…"``: (4N) Float}: each key names the
fields in the packet's four slots (an Array3f takes three, an Array2f two, a scalar one; ``_``
is an unused slot). :func:`pack` (full-size fields, as the root read's) and :func:`put` (lane
values scattered to the full-size pixels of compacted lanes, as the specular solve's) build it;
:func:`unpack` gives a node whose fields are lazy reads of the packets (fused into the reading
kernel); :func:`gather` reads one field at other indices straight from its packet.

>>> rootw = pack(m, n, warp_root(ctx, cam_new, root, loc, valid, mats))   # doctest: +SKIP
>>> dr.eval(*rootw.packets.values())                                       # doctest: +SKIP
>>> unpack(m, n, rootw).normal                                             # doctest: +SKIP
"""
from __future__ import annotations

from dataclasses import replace

import drjit as dr

#: the fields that travel in packets, by slot count (``u``: UInt32 bits, ``b``: Bool as 0/1);
#: vectors first, in this order, then the scalars fill their free slots
FIELDS = {"rgb": 3, "P": 3, "dir_in": 3, "normal": 3, "naive": 3, "sub": 3, "loc": 2, "material": "u", "inf": "b",
          "inside": "b", "delta": 1, "iters": 1, "rigid": 1, "hole_naive": 1, "delta_parent": 1,
          "unsure": 1}


def _width(kind) -> int:
    return kind if isinstance(kind, int) else 1


def layout(names) -> list[list[str]]:
    """The packets of the fields ``names`` (in :data:`FIELDS` order): each vector starts a packet,
    the scalars fill the free slots, left-over scalars make packets of their own."""
    unknown = set(names) - set(FIELDS)
    if unknown:  # (a field not in FIELDS would be dropped silently)
        raise ValueError(f"packets.layout: no slot kind for {sorted(unknown)}: add them to FIELDS")
    names = [f for f in FIELDS if f in names]
    packs: list[list[str]] = []
    for f in names:
        if _width(FIELDS[f]) > 1:
            packs.append([f])
    for f in names:
        if _width(FIELDS[f]) == 1:
            room = [p for p in packs if sum(_width(FIELDS[g]) for g in p) < 4]
            if room:
                room[0].append(f)
            else:
                packs.append([f])
    return packs


def _slots(m, node_fields: dict, names: list[str]) -> list:
    """The four Float slots of one packet."""
    out = []
    for f in names:
        v, kind = node_fields[f], FIELDS[f]
        if kind == "u":
            out.append(dr.reinterpret_array(m.Float, m.UInt32(v)))
        elif kind == "b":
            out.append(dr.select(v, m.Float(1.0), m.Float(0.0)))
        elif kind == 1:
            out.append(m.Float(v))
        else:
            out.extend(v[c] for c in range(kind))
    return out + [m.Float(0.0)] * (4 - len(out))


def _key(names: list[str]) -> str:
    used = sum(_width(FIELDS[f]) for f in names)
    return ",".join(names + ["_"] * (4 - used))


def _packable(node) -> list[str]:
    """The fields of ``node`` to pack: present and not a literal (a constant stays as it is)."""
    def literal(v):
        return all(a.state == dr.VarState.Literal for a in (v if dr.depth_v(v) > 1 else [v]))

    return [f for f in FIELDS if getattr(node, f, None) is not None and not literal(getattr(node, f))]


def _strip(node, packets: dict):
    names = [f for k in packets for f in k.split(",") if f != "_"]
    return replace(node, packets=packets, **{f: None for f in names})


def pack(m, n: int, node):
    """``node`` with its full-size fields (see :data:`FIELDS`) moved into packets (lazy: evaluate
    ``node.packets``); a node that is packed already or has nothing to pack is returned as it is."""
    if node.packets is not None:
        return node
    fields = {f: getattr(node, f) for f in _packable(node)}
    if not fields:
        return node
    packets = {_key(p): dr.ravel(m.Array4f(*_slots(m, fields, p))) for p in layout(fields)}
    return _strip(node, packets)


def put(m, n: int, idx, fields: dict, node):
    """``node`` with the lane values ``fields`` ({name: value on the compacted lanes ``idx``})
    scattered into packets of ``n`` pixels: one packet store per lane and packet. The pixels that
    are not lanes are left uninitialised (``dr.empty``), as ``specular_flow._put`` leaves them:
    every reader masks them by ``needed``."""
    packets = {}
    for p in layout(fields):
        buf = dr.empty(m.Float, 4 * n)
        dr.scatter(buf, m.Array4f(*_slots(m, fields, p)), idx)
        packets[_key(p)] = buf
    return replace(node, packets=packets, **{f: None for f in fields})


def _read(m, packet, names: list[str]) -> dict:
    out, s = {}, 0
    for f in names:
        if f == "_":
            s += 1
            continue
        kind = FIELDS[f]
        if kind == "u":
            out[f] = dr.reinterpret_array(m.UInt32, packet[s])
        elif kind == "b":
            out[f] = packet[s] > 0.5
        elif kind == 1:
            out[f] = m.Float(packet[s])
        else:
            out[f] = (m.Array3f if kind == 3 else m.Array2f)(*(packet[s + c] for c in range(kind)))
        s += _width(kind)
    return out


def unpack(m, n: int, node):
    """``node`` with its packed fields as lazy full-size reads of the packets (``packets`` kept, for
    :func:`gather`); a node without packets is returned as it is."""
    if node is None or node.packets is None:
        return node
    idx = dr.arange(m.UInt32, n)
    vals = {}
    for k, buf in node.packets.items():
        vals.update(_read(m, dr.gather(m.Array4f, buf, idx), k.split(",")))
    return replace(node, **vals)


def gather(m, node, name: str, tp, idx, active=True):
    """Field ``name`` of ``node`` at the pixels ``idx`` (0 where not ``active``): one packet load
    from its packet, if packed (else a gather of the field)."""
    for k, buf in (node.packets or {}).items():
        names = k.split(",")
        if name in names:
            return _read(m, dr.gather(m.Array4f, buf, idx, active), names)[name]
    return dr.gather(tp, getattr(node, name), idx, active)


def reader(m, node, name: str, value):
    """``read(index, active)``: field ``name`` of ``node`` gathered from its packet (as
    :func:`gather`), where ``value`` is that field as :func:`unpack` made it (a lazy read that an
    evaluation would write out in full); else None."""
    if node.packets is None or value is not getattr(node, name) or not any(name in k.split(",") for k in node.packets):
        return None
    tp = m.Array3f if FIELDS[name] == 3 else m.Float
    return lambda idx, active: gather(m, node, name, tp, idx, active)
