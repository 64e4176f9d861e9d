"""Perception input: obstacle event schema, zenoh link, thread-safe inbox and the tracked-obstacle table.

Modules:
    schema      obstacle event JSON schema v1 (docs/perception.md): validate, encode, reject
    obstacles   thread-safe inbox of obstacle events and the tracked-obstacle table
    zenoh_link  zenoh session, obstacle / liveliness / command subscribers, status publisher
"""
