"""Pictures of a reconfiguration: the video of an execution and the paper's figures.

:mod:`~maniskill_recon.render.recorder` keeps what the physics did (poses, joints, the move in
progress) at a fixed simulated rate while a plan executes; :mod:`~maniskill_recon.render.scene`
draws such a state in one SAPIEN scene seen by one fixed camera
(:mod:`~maniskill_recon.render.camera`), with module types in the colours of
:mod:`~maniskill_recon.render.palette`; :mod:`~maniskill_recon.render.overlay` writes the text and
the legend on a frame and :mod:`~maniskill_recon.render.video` picks the frames the playback needs
and writes the mp4. :mod:`~maniskill_recon.render.figures` draws Fig. 10-12.
"""
