"""The CAN database (``generated/tunnelbot.dbc``): every CAN message for every slave id, for CAN tools."""

from __future__ import annotations

from .spec import F32_MAX, Spec

__all__ = ["dbc"]


# ============================================================================= DBC
def _dbc_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in text)


def dbc(spec: Spec) -> str:
    o = [
        'VERSION ""\n',
        "NS_ :\n",
        "BS_:\n",
        "BU_: HOST " + " ".join(f"SLAVE{s}" for s in spec.can.slave_ids) + "\n",
    ]
    comments: list[str] = []
    values: list[str] = []
    for msg in spec.can_messages:
        for slave in spec.can.slave_ids:
            can_id = msg.base_id + slave
            sender = "HOST" if msg.direction == "host_to_slave" else f"SLAVE{slave}"
            receiver = f"SLAVE{slave}" if msg.direction == "host_to_slave" else "HOST"
            o.append(f"BO_ {can_id} {msg.name}_{slave}: {msg.size} {sender}")
            bit = 0
            for f in msg.fields:
                ft = f.ftype
                for i in range(ft.count):
                    sig = f"{f.name}_{i}" if ft.is_array else f.name
                    width = ft.item_size * 8
                    signed = "-" if ft.base[0] == "i" else "+"
                    scale = f.scale or 1
                    if ft.is_float:
                        lo, hi = -F32_MAX, F32_MAX
                    else:
                        rlo, rhi = f.raw_bounds
                        lo, hi = rlo * scale, rhi * scale
                    unit = (f.unit or "").replace('"', "'")
                    o.append(f' SG_ {sig} : {bit}|{width}@1{signed} ({scale!r},0) [{lo!r}|{hi!r}] "{unit}" {receiver}')
                    if ft.is_float:
                        values.append(f"SIG_VALTYPE_ {can_id} {sig} : 1;")
                    if f.enum:
                        table = " ".join(f'{v} "{k}"' for k, v in spec.enums[f.enum].values.items())
                        values.append(f"VAL_ {can_id} {sig} {table} ;")
                    if f.description:
                        comments.append(f'CM_ SG_ {can_id} {sig} "{f.description.replace(chr(34), chr(39))}";')
                    bit += width
            o.append("")
            comments.append(f'CM_ BO_ {can_id} "{msg.description.replace(chr(34), chr(39))}";')
    o.append("")
    o.extend(comments)
    o.extend(values)
    return "\n".join(o) + "\n"
