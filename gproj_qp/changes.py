"""One count of the changes a compiled cycle must see.

Every setter of a task's gains or target, every transition or contact switch added or
dropped, every new schedule adds one to ``CHANGES[0]`` once the new value is in place. A
compiled cycle (:mod:`gproj_qp.controllers.compiled`) compares it with the count it last
saw, once per cycle: while it is unchanged nothing needs looking at; when it moved, the
objects' own revisions (``_rev``) say which to hand to the core again.
"""

from __future__ import annotations

__all__ = ["CHANGES"]

CHANGES = [0]
