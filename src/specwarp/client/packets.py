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
#: the vectors of three in this order each start a packet; the rest (an Array2f as two slots
#: ``name.x``, ``name.y``) fill the free slots in this order
FIELDS = {"P": 3, "dir_in": 3, "normal": 3, "rgb": 3, "naive": 3, "sub": 3, "loc": 2, "material": "u", "inf": "b",
          "inside": "b", "delta": 1, "iters": 1, "rigid": 1, "hole_naive": 1, "delta_parent": 1,
          "unsure": 1}

#: a material index and a Bool in one slot: the index's bits with the Bool as bit 31 (where both
#: are packed; the root's, which the children's compaction reads together)
_MAT_INF = "material+inf"


def _slot_items(names) -> list[str]:
    """The slot items of the fields ``names`` (in :data:`FIELDS` order): a vector of three is one
    item (three slots), every other item takes one slot."""
    unknown = set(names) - set(FIELDS)
    if unknown:  # (a field not in FIELDS would be dropped silently)
        raise ValueError(f"packets.layout: no slot kind for {sorted(unknown)}: add them to FIELDS")
    out = []
    for f in (f for f in FIELDS if f in names):
        if FIELDS[f] == 2:
            out += [f + ".x", f + ".y"]
        elif f == "inf" and "material" in names:
            continue
        else:
            out.append(_MAT_INF if f == "material" and "inf" in names else f)
    return out


def _width(item: str) -> int:
    return 3 if FIELDS.get(item) == 3 else 1


def layout(names) -> list[list[str]]:
    """The packets of the fields ``names``: [[slot item, …] per packet] (see :data:`FIELDS`)."""
    items = _slot_items(names)
    packs = [[f] for f in items if _width(f) == 3]
    for f in (f for f in items if _width(f) == 1):
        room = [p for p in packs if sum(_width(g) for g in p) < 4]
        if room:
            room[0].append(f)
        else:
            packs.append([f])
    return packs


def _slots(m, fields: dict, items: list[str]) -> list:
    """The four Float slots of one packet."""
    out = []
    for f in items:
        if f == _MAT_INF:
            bits = m.UInt32(fields["material"]) | dr.select(fields["inf"], m.UInt32(1 << 31), m.UInt32(0))
            out.append(dr.reinterpret_array(m.Float, bits))
        elif "." in f:
            name, c = f.split(".")
            out.append(fields[name]["xyz".index(c)])
        elif FIELDS[f] == "u":
            out.append(dr.reinterpret_array(m.Float, m.UInt32(fields[f])))
        elif FIELDS[f] == "b":
            out.append(dr.select(fields[f], m.Float(1.0), m.Float(0.0)))
        elif FIELDS[f] == 1:
            out.append(m.Float(fields[f]))
        else:
            out.extend(fields[f][c] for c in range(3))
    return out + [m.Float(0.0)] * (4 - len(out))


def _key(items: list[str]) -> str:
    return ",".join(items + ["_"] * (4 - sum(_width(f) for f in items)))


def _fields_of(key: str) -> set:
    """The fields a packet's key holds (of ``material+inf`` both, of ``loc.x`` ``loc``)."""
    out = set()
    for f in key.split(","):
        if f != "_":
            out.update(f.split("+") if f == _MAT_INF else [f.split(".")[0]])
    return out


def _packable(node) -> list[str]:
    """The fields of ``node`` to pack: present and not a literal (a constant stays as it is)."""
    def literal(v):
        return all(a.state == dr.VarState.Literal for a in (v if dr.depth_v(v) > 1 else [v]))

    return [f for f in FIELDS if getattr(node, f, None) is not None and not literal(getattr(node, f))]


def pack(m, n: int, node, dense: list[str] | None = None):
    """``node`` with its full-size fields (see :data:`FIELDS`) moved into packets (lazy: evaluate
    ``node.packets``); a node that is packed already or has nothing to pack is returned as it is.

    ``dense``: the slot items in this order, four per packet (a vector's components ``name.x``,
    ``name.y``, ``name.z`` may lie in two packets; ``material+inf`` one slot): the fields it names
    are packed so, the others (as ``loc`` of the root, whose fixed point wrote it already) stay
    as they are."""
    if node.packets is not None:
        return node
    fields = {f: getattr(node, f) for f in _packable(node)}
    if dense is not None:
        fields = {f: v for f, v in fields.items() if f in _fields_of(",".join(dense))}
    if not fields:
        return node
    packs = layout(fields) if dense is None else [dense[i:i + 4] for i in range(0, len(dense), 4)]
    packets = {_key(p): dr.ravel(m.Array4f(*_slots(m, fields, p))) for p in packs}
    return replace(node, packets=packets, **{f: None for f in fields})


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


def _read(m, packets: dict, want: set | None = None) -> dict:
    """The fields in ``packets`` ({key: Array4f packet read}) (only those in ``want``)."""
    slots, out = {}, {}
    for key, v in packets.items():
        s = 0
        for f in key.split(","):
            if f in FIELDS and FIELDS[f] == 3:
                slots[f] = m.Array3f(v[s], v[s + 1], v[s + 2])
            elif f != "_":
                slots[f] = v[s]
            s += _width(f) if f != "_" else 1
    for f, v in slots.items():
        if f == _MAT_INF:
            bits = dr.reinterpret_array(m.UInt32, v)
            out["material"], out["inf"] = bits & m.UInt32(0x7FFF_FFFF), (bits >> 31) != 0
        elif f.endswith(".x") and f[:-2] + ".z" in slots:  # (a vector split over slots)
            out[f[:-2]] = m.Array3f(v, slots[f[:-2] + ".y"], slots[f[:-2] + ".z"])
        elif f.endswith(".x") and f[:-2] + ".y" in slots:
            out[f[:-2]] = m.Array2f(v, slots[f[:-2] + ".y"])
        elif "." in f:
            continue
        elif FIELDS[f] == "u":
            out[f] = dr.reinterpret_array(m.UInt32, v)
        elif FIELDS[f] == "b":
            out[f] = v > 0.5
        elif FIELDS[f] == 1:
            out[f] = m.Float(v)
        else:
            out[f] = v
    return {f: v for f, v in out.items() if want is None or f in want}


def unpack(m, n: int, node):
    """``node`` with its packed fields as lazy full-size reads of the packets (``packets`` kept, for
    :func:`gather`); a node without packets is returned as it is."""
    if node is None or node.packets is None:
        return node
    idx = dr.arange(m.UInt32, n)
    return replace(node, **_read(m, {k: dr.gather(m.Array4f, buf, idx) for k, buf in node.packets.items()}))


def reread(m, n: int, node, names):
    """``node`` with its fields ``names`` read again from its packets (lazy reads formed here, so
    that a reader inside a symbolic ``if`` loads them only there: a read formed outside the branch
    is placed before it); a field that is not packed is kept as it is."""
    if node is None or node.packets is None:
        return node
    idx = dr.arange(m.UInt32, n)
    tps = {f: (m.Array3f if FIELDS[f] == 3 else m.Float) for f in names if FIELDS.get(f) in (1, 3)}
    return replace(node, **{f: gather(m, node, f, tp, idx) for f, tp in tps.items()
                            if any(f in _fields_of(k) for k in node.packets)})


def gather(m, node, name: str, tp, idx, active=True):
    """Field ``name`` of ``node`` at the pixels ``idx`` (0 where not ``active``): one packet load
    per packet that holds it, if packed (else a gather of the field)."""
    keys = [k for k in (node.packets or {}) if name in _fields_of(k)]
    if not keys:
        return dr.gather(tp, getattr(node, name), idx, active)
    return _read(m, {k: dr.gather(m.Array4f, node.packets[k], idx, active) for k in keys}, {name})[name]


def reader(m, node, name: str, value):
    """``read(index, active)``: field ``name`` of ``node`` gathered from its packet (as
    :func:`gather`), where ``value`` is that field as :func:`unpack` made it (a lazy read that an
    evaluation would write out in full); else None."""
    if node.packets is None or value is not getattr(node, name) or not any(name in _fields_of(k) for k in node.packets):
        return None
    tp = m.Array3f if FIELDS[name] == 3 else m.Float
    return lambda idx, active: gather(m, node, name, tp, idx, active)
