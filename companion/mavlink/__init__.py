"""MAVLink for the project: one dialect (MAVLink 2, pymavlink only as codec), an asyncio UDP
link and the TCP and serial ones (with their URLs), PX4 mode and parameter encodings, typed
enums. Shared by the stub and the companion.
"""
