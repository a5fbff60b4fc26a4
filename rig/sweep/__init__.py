"""The rig process's package (``python -m rig.sweep.rig_process``): its core, the sweep
runner, the PLC driver, the channel's servers, the e-stop listener, the export inbox, the live
simulator. The API process (rig.api) loads only the five modules both use (``model_versions``,
``events``, ``eta``, ``paths``, ``unrecorded``); tests/integration/test_import_contract.py holds
both sides to it. Import nothing here: the package is loaded by both processes.
"""
