"""Component paths and sockets of an OpenSim document, shared by the model reader
(``osim.py``), the path reader (``osim_paths.py``) and the Scale tool's document walk."""
from __future__ import annotations

from ..xmlsafe import child, children, text


def normpath(p: str) -> str:
    """Absolute component path with ``.``/``..``/empty parts resolved (``/a/b/../c`` → ``/a/c``)."""
    out: list[str] = []
    for part in p.split("/"):
        if part in ("", "."):
            continue
        if part == "..":
            if out:
                out.pop()
            continue
        out.append(part)
    return "/" + "/".join(out)


def socket_text(el, name: str) -> str | None:
    """The connectee path of socket ``name`` in any layout OpenSim 4.6 reads: ``<socket_N>``
    (30517+), ``<socket_N_connectee_name>`` (30510..30516), ``<connector_N_connectee_name>``
    (30508, 30509), ``<connectors><Connector_X_ name="N"><connectee_name>`` (30500..30507);
    None when the element has none."""
    for tag in (f"socket_{name}", f"socket_{name}_connectee_name", f"connector_{name}_connectee_name"):
        c = child(el, tag)
        if c is not None:
            return (c.text or "").strip()
    conns = child(el, "connectors")
    for c in children(conns) if conns is not None else []:
        if c.get("name") == name:
            return (text(c, "connectee_name", "") or "").strip()
    return None
