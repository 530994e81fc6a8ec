"""How bus traffic maps onto MCAP channels, for the writer and the readers alike.

One channel per Zenoh key: ``topic`` = key, ``message_encoding`` = ``msgpack``, the schema
named as the message's schema (``veg.RGBDFrame``) with a JSON Schema of its wire map, and
the Zenoh encoding kept in the channel metadata so that replay republishes it unchanged.
``log_time`` is the receive time, ``publish_time`` the header's ``stamp_ns``. Payloads that
are no veg message go on a channel of their own, ``@undecodable/<key>`` (no schema).
"""

MESSAGE_ENCODING = "msgpack"
UNDECODABLE = "@undecodable/"  # topic prefix of the channels of payloads that are no veg message
