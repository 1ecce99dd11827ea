"""The Waymo Open Motion Dataset source: TFRecord framing (``tfrecord``), the ``Scenario`` message schema
(``schema``), the map conversion (``map``) and the reader (``reader``: ``load_womd``, ``find_womd``)."""

from rl_prior.data.womd.reader import find_womd, load_womd
from rl_prior.data.womd.tfrecord import read_record, write_tfrecord

__all__ = ["find_womd", "load_womd", "read_record", "write_tfrecord"]
