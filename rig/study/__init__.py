"""Model studies at scale: operating envelope and global sensitivity.

The study code builds parameter sets, runs them through rig.model.executor and reduces them
with rig.model.metrics; all physics stays in rig.model.
"""
