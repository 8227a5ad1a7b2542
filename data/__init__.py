"""The project's committed data, shipped as the package data of ``softsmc.data``.

``paper/`` holds the paper's numbers, ``configs/`` the pipelines' settings and ``samples/`` small
sample inputs. Read it through :func:`softsmc.params.data_dir`, which returns this folder as a path.
"""
