"""Where numba and torch inductor keep their caches when the project runs outside a checkout (a served model).

:func:`use_cache_dirs` points ``NUMBA_CACHE_DIR`` and ``TORCHINDUCTOR_CACHE_DIR`` at the state folder unless
they are set already (``tasks.env`` sets them inside a checkout; a logged pyfunc, which ships ``garmage/``
but not ``tasks/``, calls this before torch or numba is imported): ``$GARMAGE_STATE``, else
``$XDG_STATE_HOME/garmagenet`` or ``~/.local/state/garmagenet``. So numba never writes into the installed
package and no empty ``$TMPDIR/torchinductor_<user>/`` is left behind.
"""

from __future__ import annotations

import os
from pathlib import Path


def use_cache_dirs() -> None:
    xdg = os.environ.get("XDG_STATE_HOME", "")
    base = Path(xdg) / "garmagenet" if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "state" / "garmagenet"
    st = Path(os.environ.get("GARMAGE_STATE") or base)
    os.environ.setdefault("NUMBA_CACHE_DIR", str(st / "numba"))
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(st / "torchinductor"))
