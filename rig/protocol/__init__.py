"""The vocabulary the rig process, the API process and the dashboard share.

- ``rig.protocol.states``: the sweep and point states and their transitions, as one table;
- ``rig.protocol.events``: the event kinds the stream carries, the payload of each, what each
  means to a client, and the kinds of a sweep's own record;
- ``rig.protocol.runs``: the valve modes and the kinds of metrics;
- ``rig.protocol.errors``: the kinds of refusal and their HTTP status;
- ``rig.protocol.request``: the sweep request (grid, periods, target amplitudes) as both check it;
- ``rig.protocol.wire``: the typed records of the local channel between the API process and the
  rig process; ``rig.protocol.channel``: its socket names, line framing and refusals as exceptions
  (the client is rig.api.channel, the servers rig.sweep.channel).

``states``, ``events``, ``runs`` and ``errors`` import nothing else of ``rig`` but ``rig.errors``
(the base exception). ``request``, ``wire`` and ``channel`` also load the error classes of
``rig.plc`` and ``rig.store`` and the command table of ``rig.model``; none of them loads
``rig.sweep``, ``rig.api`` or ``rig.auth`` (tests/integration/test_import_contract.py), so any
process may use the package.
"""
