"""MCAP logs of the bus: self-describing, crash-safe, readable without the repository.

- :mod:`bus.mcaplog.schema`  topics, JSON schemas and the frame encoding (the file layout)
- :mod:`bus.mcaplog.writer`  :class:`McapLogWriter`, a ``can.Listener`` (``loaderbus log``)
- :mod:`bus.mcaplog.reader`  :func:`load_log` -> :class:`DecodedLog`, :func:`iter_frames`
- :mod:`bus.mcaplog.scan`    a front-to-back scan of the file into record columns (stops
  cleanly at the end of a truncated file)
- :mod:`bus.mcaplog.columns` the bulk decoder: every message's signals and validity
  (CRC, counter, range) column-wise, with the codec's rules
- :mod:`bus.mcaplog.recover` :func:`recover` a truncated file (``loaderbus recover``)
- :mod:`bus.mcaplog.plugin`  the ``.mcap`` file format for python-can's tools
"""

from bus.mcaplog.reader import DecodedLog, FrameTable, MessageSeries, iter_frames, load_log
from bus.mcaplog.recover import recover
from bus.mcaplog.writer import McapLogWriter

__all__ = [
    "DecodedLog",
    "FrameTable",
    "McapLogWriter",
    "MessageSeries",
    "iter_frames",
    "load_log",
    "recover",
]
