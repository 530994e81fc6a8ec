"""How bus traffic maps onto MCAP channels, for the writer and the readers alike.

One channel per Zenoh key: ``topic`` = key, ``message_encoding`` = ``msgpack``, the schema
named as the message's schema (``veg.RGBDFrame``) with a JSON Schema of its wire map, and
the Zenoh encoding kept in the channel metadata so that replay republishes it unchanged.
``log_time`` is the receive time, ``publish_time`` the header's ``stamp_ns``. Payloads that
are no veg message go on a channel of their own, ``@undecodable/<key>`` (no schema). Foxglove
views (common/views) go on channels whose topic starts with ``/``, which no Zenoh key can: readers
leave them out unless asked (``common.recording.reader.read(views=True)``).
"""

MESSAGE_ENCODING = "msgpack"
UNDECODABLE = "@undecodable/"  # topic prefix of the channels of payloads that are no veg message
VIEW_PREFIX = "/"  # topic prefix of the Foxglove view channels (common.views.convert)
