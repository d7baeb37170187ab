"""``python -m torch_nnosc`` is the ``nnosc`` command."""

import os
import signal
from types import FrameType


# Ctrl-C while the command's own modules load: one line, exit 130
def _interrupted(signum: int, frame: FrameType | None) -> None:
    os.write(2, b"nnosc: interrupted\n")
    os._exit(130)


_previous = (
    signal.signal(signal.SIGINT, _interrupted)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler
    else None
)

from torch_nnosc.cli import main  # noqa: E402

if _previous is not None:
    signal.signal(signal.SIGINT, _previous)  # main() takes over

raise SystemExit(main())
