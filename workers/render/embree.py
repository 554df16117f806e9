"""Embree 4's C API, called directly: a triangle scene on shared buffers and
first-hit ray queries from a numba kernel.

The Embree library is the one the ``embreex`` wheel ships (``embreex.libs``).
``embreex``'s own wrapper is not used because it copies the mesh into Embree's
buffers one element at a time through untyped NumPy indexing, with the GIL held:
at a million faces that copy costs more than building the BVH
(benchmarks/results/ray_backend.md).

Here the scene reads the vertex and index arrays in place
(``rtcSetSharedGeometryBuffer``), and :func:`_intersect` calls ``rtcIntersect1``
per ray through its address (an LLVM call of a pointer passed in as an integer,
so the kernel is cached like any other), without the GIL. The queries are the
wrapper's: the same scene flag (robust), the same single-ray query with
``tnear`` 0, ``tfar`` 10³⁷, every mask bit; tests check that the hits are
identical.

Where the library cannot be found or is not Embree 4 (an ``embreex`` wheel
laid out differently, an older release), :class:`Scene` falls back to
``embreex``'s wrapper with the same interface and results.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from workers.config import job_threads

# Embree 4's enums (rtcore_common.h, rtcore_buffer.h, rtcore_geometry.h, rtcore_scene.h).
_GEOMETRY_TYPE_TRIANGLE = 0
_BUFFER_TYPE_INDEX, _BUFFER_TYPE_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_SCENE_FLAG_ROBUST = 1 << 2
_DEVICE_PROPERTY_VERSION_MAJOR = 1
_INVALID_ID = 0xFFFFFFFF

# RTCRayHit, as float32 words: RTCRay (org 0–2, tnear 3, dir 4–6, time 7, tfar 8,
# mask 9, id 10, flags 11) then RTCHit (Ng 12–14, u 15, v 16, primID 17, geomID 18,
# instID 19, and instPrimID 20 in builds with instance arrays). 16-byte aligned;
# the scratch record is 32 words, room for either layout.
_RECORD_WORDS = 32


def _find_library() -> Path | None:
    try:
        import embreex
    except ImportError:
        return None
    package = Path(embreex.__file__).parent
    for folder in (package.parent / "embreex.libs", package / ".dylibs", package):
        for pattern in ("libembree4*.so*", "libembree4*.dylib", "embree4*.dll"):
            found = sorted(folder.glob(pattern))
            if found:
                return found[0]
    return None


class _Library:
    """The loaded library with its functions' signatures, or None fields when absent."""

    def __init__(self) -> None:
        self.lib = None
        self.intersect1 = 0
        path = _find_library()
        if path is None:
            return
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:
            return
        vp, uint, size = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
        for name, restype, argtypes in (
            ("rtcNewDevice", vp, [ctypes.c_char_p]),
            ("rtcReleaseDevice", None, [vp]),
            ("rtcGetDeviceError", ctypes.c_int, [vp]),
            ("rtcGetDeviceProperty", ctypes.c_ssize_t, [vp, ctypes.c_int]),
            ("rtcNewScene", vp, [vp]),
            ("rtcReleaseScene", None, [vp]),
            ("rtcSetSceneFlags", None, [vp, ctypes.c_int]),
            ("rtcCommitScene", None, [vp]),
            ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
            ("rtcSetSharedGeometryBuffer", None, [vp, ctypes.c_int, uint, ctypes.c_int, vp,
                                                  size, size, size]),
            ("rtcCommitGeometry", None, [vp]),
            ("rtcAttachGeometry", uint, [vp, vp]),
            ("rtcReleaseGeometry", None, [vp]),
        ):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
        device = lib.rtcNewDevice(b"threads=1")
        if not device:
            return
        major = lib.rtcGetDeviceProperty(device, _DEVICE_PROPERTY_VERSION_MAJOR)
        lib.rtcReleaseDevice(device)
        if major != 4:  # rtcIntersect1's signature is Embree 4's
            return
        self.lib = lib
        self.intersect1 = ctypes.cast(lib.rtcIntersect1, ctypes.c_void_p).value


_library: _Library | None = None


def _loaded() -> _Library:
    global _library
    if _library is None:
        _library = _Library()
    return _library


def direct_available() -> bool:
    """Whether Embree 4's library was found and :class:`Scene` calls it directly."""
    return _loaded().lib is not None


@intrinsic
def _call_intersect1(typingctx, function, scene, rayhit):
    """``rtcIntersect1(scene, rayhit, NULL)`` through the function's address."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        byte_ptr = ir.IntType(8).as_pointer()
        fn_type = ir.FunctionType(ir.VoidType(), [byte_ptr, byte_ptr, byte_ptr])
        fn = builder.inttoptr(args[0], fn_type.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], byte_ptr),
                          builder.inttoptr(args[2], byte_ptr), ir.Constant(byte_ptr, None)])
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(cache=True, nogil=True)
def _intersect(function, scene, origins, directions, prim, u, v, tfar, lo, hi):
    """First hits of rays lo … hi − 1 (``directions`` of one row: the same for all)."""
    scratch = np.zeros(_RECORD_WORDS + 4, dtype=np.float32)
    start = ((16 - scratch.ctypes.data % 16) % 16) // 4
    record = scratch[start:start + _RECORD_WORDS]
    words = record.view(np.uint32)
    address = np.uint64(record.ctypes.data)
    step = 1 if directions.shape[0] > 1 else 0
    for i in range(lo, hi):
        j = i * step
        record[0], record[1], record[2] = origins[i, 0], origins[i, 1], origins[i, 2]
        record[4], record[5], record[6] = directions[j, 0], directions[j, 1], directions[j, 2]
        record[3] = record[7] = 0.0  # tnear, time
        record[8] = np.float32(1e37)
        words[9], words[10], words[11] = _INVALID_ID, 0, 0
        words[17], words[18], words[19] = _INVALID_ID, _INVALID_ID, _INVALID_ID
        _call_intersect1(np.uint64(function), np.uint64(scene), address)
        if words[18] == _INVALID_ID:
            prim[i], u[i], v[i] = -1, 0.0, 0.0
        else:
            prim[i], u[i], v[i] = np.int32(words[17]), record[15], record[16]
        tfar[i] = record[8]


class Scene:
    """One triangle mesh in an Embree scene (robust traversal), committed (BVH built)
    on construction.

    ``vertices`` (n, 3) and ``faces`` (m, 3) are copied once into float32 / uint32
    arrays that Embree then reads in place for the scene's life.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        faces = np.asarray(faces)
        # Embree reads vertices by these indices without checking them: one out of
        # range would read outside the buffer, so it is refused here.
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError("face indices out of range of the vertices")
        loaded = _loaded()
        self._fallback = None
        if loaded.lib is None:
            self._fallback = _WrapperScene(vertices, faces)
            return
        lib = self._lib = loaded.lib
        self._function = loaded.intersect1
        n = len(vertices)
        # Embree reads vertices with 16-byte loads: one float of padding past the last.
        self._vertices = np.zeros(3 * n + 1, dtype=np.float32)
        self._vertices[:3 * n] = np.asarray(vertices, dtype=np.float32).ravel()
        self._faces = np.ascontiguousarray(faces, dtype=np.uint32)
        # Embree's own threads build the BVH: as many as the job may use.
        self._scene = None
        self._device = lib.rtcNewDevice(f"threads={job_threads()}".encode())
        if not self._device:
            raise RuntimeError("Embree could not create a device")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST)
        geometry = lib.rtcNewGeometry(self._device, _GEOMETRY_TYPE_TRIANGLE)
        lib.rtcSetSharedGeometryBuffer(geometry, _BUFFER_TYPE_VERTEX, 0, _FORMAT_FLOAT3,
                                       self._vertices.ctypes.data, 0, 12, n)
        lib.rtcSetSharedGeometryBuffer(geometry, _BUFFER_TYPE_INDEX, 0, _FORMAT_UINT3,
                                       self._faces.ctypes.data, 0, 12, len(self._faces))
        lib.rtcCommitGeometry(geometry)
        lib.rtcAttachGeometry(self._scene, geometry)
        lib.rtcReleaseGeometry(geometry)
        lib.rtcCommitScene(self._scene)
        error = lib.rtcGetDeviceError(self._device)
        if error:
            self.close()
            raise RuntimeError(f"Embree could not build the scene (error {error})")

    def intersect(self, origins: np.ndarray, directions: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray: (face id, −1 on a miss; u; v, 0 on a miss; distance
        along the direction, 10³⁷ on a miss). ``directions``: one per ray, or one row for all.
        Runs on the calling thread, without the GIL."""
        origins = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        directions = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        if self._fallback is not None:
            return self._fallback.intersect(origins, directions)
        n = len(origins)
        prim = np.empty(n, dtype=np.int32)
        u, v, tfar = (np.empty(n, dtype=np.float32) for _ in range(3))
        _intersect(self._function, self._scene, origins, directions, prim, u, v, tfar, 0, n)
        return prim, u, v, tfar

    def close(self) -> None:
        if self._fallback is None and self._scene is not None:
            self._lib.rtcReleaseScene(self._scene)
            self._lib.rtcReleaseDevice(self._device)
            self._scene = self._device = None

    def __del__(self):
        try:
            self.close()
        except AttributeError:  # construction failed before the handles existed
            pass


class _WrapperScene:
    """The same scene and queries through ``embreex``'s wrapper."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        self._geometry = TriangleMesh(self._scene, np.asarray(vertices, dtype=np.float32),
                                      np.asarray(faces, dtype=np.int32))

    def intersect(self, origins, directions):
        if len(directions) == 1 and len(origins) > 1:
            directions = np.broadcast_to(directions, origins.shape).copy()
        out = self._scene.run(origins, directions, output=1)
        hit = out["geomID"] >= 0
        prim = np.where(hit, out["primID"], -1).astype(np.int32)
        zero = np.float32(0.0)
        return prim, np.where(hit, out["u"], zero), np.where(hit, out["v"], zero), out["tfar"]


__all__ = ["Scene", "direct_available"]
