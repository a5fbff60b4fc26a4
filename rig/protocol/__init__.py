"""The vocabulary the rig process, the API process and the dashboard share (issue 28).

- ``rig.protocol.states``: the sweep and point states and their transitions, as one table;
- ``rig.protocol.events``: the event kinds the stream carries, the payload of each, what each
  means to a client, and the kinds of a sweep's own record;
- ``rig.protocol.runs``: the valve modes and the kinds of metrics;
- ``rig.protocol.errors``: the kinds of refusal and their HTTP status.

This package imports nothing else of ``rig`` but ``rig.errors`` (the base exception), so any
process may use it.
"""
