"""The vocabulary the rig process, the API process and the dashboard share (issue 28).

``rig.protocol.states``: the sweep and point states and their transitions, as one table.
This package imports nothing else of ``rig``, so any process may use it.
"""
