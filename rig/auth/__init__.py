"""Who may call the service: one package for authentication and the checks of who is calling.

- ``rig.auth.token_record``: the token's salted SHA-256 and expiry (``TokenState``) and the record
  of them that ``rig serve`` keeps in its channel directory, shared by every API worker and the
  rig process's e-stop listener;
- ``rig.auth.token_guard``: the API's bearer-token guard (``TokenGuard``): check, rotation,
  lifetime (API process; it answers with FastAPI's ``HTTPException``);
- ``rig.auth.listener``: the e-stop listener's check of the same token (rig process);
- ``rig.auth.origins``: the names the service answers to, behind the Host and Origin checks of the
  API's guards (rig.api.guards) and of the e-stop listener.

This ``__init__`` imports nothing: the rig process loads ``token_record``, ``listener`` and
``origins`` only, never ``token_guard`` (and so never FastAPI; tests/integration/test_import_contract.py).
"""
