"""Mesh input/output for the worker pipeline.

- :mod:`workers.mesh.load`: ``load_mesh(path, fmt) -> LoadedMesh`` (OBJ, PLY, STL, OFF,
  GLB, glTF with embedded buffers), scenes baked into one mesh.
- :mod:`workers.mesh.repair`: ``prepare_surface(mesh) -> Surface``: welded, cleaned surface
  for the saliency methods plus the map back to the input's vertex order.
- :mod:`workers.mesh.export`: ``export_saliency_glb`` (COLOR_0 + ``_SALIENCY_<METHOD>``)
  and ``export_npz``.
- :mod:`workers.mesh.errors`: ``MeshError(code, message)``, the one bad-input exception.
- :mod:`workers.mesh.gltf_container`: GLB chunk reader/writer used by load and export.
"""
