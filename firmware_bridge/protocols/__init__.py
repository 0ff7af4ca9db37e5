"""Protocol codecs: bytes <-> messages, pure functions, no I/O.

``p2os_framing`` (FA FB framing, checksum, incremental decoder),
``p2os_commands`` (client commands), ``p2os_packets`` (server packets).
"""
