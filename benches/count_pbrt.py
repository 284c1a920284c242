#!/usr/bin/env python3
"""Independent triangle / instance counter for pbrt-v4 scene files.

Usage: count_pbrt.py SCENE.pbrt [--json]

Follows Include/Import (paths relative to the directory of the top-level
scene file, as pbrt-v4 does), reads PLY headers (and face lists, to turn
quads/polygons into triangle counts), counts:
  * distinct triangles: every trianglemesh / plymesh statement counted once
    (shapes inside ObjectBegin/ObjectEnd counted once per object definition)
  * instances: number of ObjectInstance statements
  * instanced triangles: non-instanced triangles + sum over instances of
    the triangle count of the referenced object
Only the pbrt text format is handled (no pbrt-v4 binary .pbrt.gz chunks).
"""
import gzip
import json
import os
import re
import sys

import numpy as np

TOKEN_RE = re.compile(rb'"[^"]*"|\[|\]|#[^\n]*|[^\s\[\]"#]+')
PLY_TYPES = {
    b'char': 'i1', b'int8': 'i1', b'uchar': 'u1', b'uint8': 'u1',
    b'short': 'i2', b'int16': 'i2', b'ushort': 'u2', b'uint16': 'u2',
    b'int': 'i4', b'int32': 'i4', b'uint': 'u4', b'uint32': 'u4',
    b'float': 'f4', b'float32': 'f4', b'double': 'f8', b'float64': 'f8',
}


def open_maybe_gz(path):
    with open(path, 'rb') as f:
        magic = f.read(2)
    return gzip.open(path, 'rb') if magic == b'\x1f\x8b' else open(path, 'rb')


def ply_triangles(path):
    """Return (triangles, faces, vertices) of a PLY file."""
    with open_maybe_gz(path) as f:
        data = f.read()
    end = data.index(b'end_header')
    end = data.index(b'\n', end) + 1
    header = data[:end].decode('latin1').split('\n')
    fmt = None
    elements = []  # (name, count, [props])
    for line in header:
        p = line.split()
        if not p:
            continue
        if p[0] == 'format':
            fmt = p[1]
        elif p[0] == 'element':
            elements.append((p[1], int(p[2]), []))
        elif p[0] == 'property':
            if p[1] == 'list':
                elements[-1][2].append(('list', p[2].encode(), p[3].encode(), p[4]))
            else:
                elements[-1][2].append(('scalar', p[1].encode(), None, p[2]))
    nverts = next((c for n, c, _ in elements if n == 'vertex'), 0)
    nfaces = next((c for n, c, _ in elements if n == 'face'), 0)
    if nfaces == 0:
        return 0, 0, nverts
    if fmt == 'ascii':
        lines = data[end:].split(b'\n')
        idx = 0
        tris = 0
        for name, count, props in elements:
            if name == 'face':
                for l in lines[idx:idx + count]:
                    k = int(l.split()[0])
                    tris += max(k - 2, 0)
                return tris, nfaces, nverts
            idx += count
    bo = '<' if fmt == 'binary_little_endian' else '>'
    off = end
    for name, count, props in elements:
        if name != 'face':
            if any(p[0] == 'list' for p in props):
                raise ValueError('list property before face element in %s' % path)
            rec = sum(np.dtype(PLY_TYPES[p[1]]).itemsize for p in props)
            off += rec * count
            continue
        # face element: assume the vertex index list is the first list and
        # other properties are fixed size (pbrt-v4 writes vertex_indices and
        # optionally a face_indices int); try the fast path (constant k)
        if len(props) == 1 or all(p[0] == 'scalar' for p in props[1:]):
            p0 = props[0]
            cnt_dt = np.dtype(bo + PLY_TYPES[p0[1]])
            idx_dt = np.dtype(bo + PLY_TYPES[p0[2]])
            rest = sum(np.dtype(PLY_TYPES[p[1]]).itemsize for p in props[1:])
            k = int(np.frombuffer(data, cnt_dt, 1, off)[0])
            stride = cnt_dt.itemsize + k * idx_dt.itemsize + rest
            if off + stride * count <= len(data):
                buf = np.frombuffer(data, np.uint8, stride * count, off).reshape(count, stride)
                ks = buf[:, :cnt_dt.itemsize].copy().view(cnt_dt).ravel()
                if np.all(ks == k):
                    return count * max(k - 2, 0), count, nverts
            # slow path: variable polygon sizes
            tris = 0
            pos = off
            for _ in range(count):
                kk = int(np.frombuffer(data, cnt_dt, 1, pos)[0])
                tris += max(kk - 2, 0)
                pos += cnt_dt.itemsize + kk * idx_dt.itemsize + rest
            return tris, count, nverts
        raise ValueError('unsupported face layout in %s' % path)
    return 0, nfaces, nverts


class Counter:
    def __init__(self, top):
        self.top = os.path.abspath(top)
        self.base = os.path.dirname(self.top)
        self.ply_cache = {}
        self.objects = {}          # name -> triangles
        self.obj_instances = {}    # name -> count of ObjectInstance
        self.cur_object = None
        self.world_tris = 0        # triangles outside object definitions
        self.shape_counts = {}
        self.distinct_tris = 0
        self.instances = 0
        self.missing = []
        self.files = []
        self.plys_used = set()

    def tokens(self, path):
        with open_maybe_gz(path) as f:
            data = f.read()
        self.files.append(path)
        for m in TOKEN_RE.finditer(data):
            t = m.group(0)
            if t[:1] == b'#':
                continue
            yield t

    def resolve(self, name):
        return name if os.path.isabs(name) else os.path.join(self.base, name)

    def parse(self, path):
        toks = self.tokens(path)
        pending = None
        while True:
            t = pending if pending is not None else next(toks, None)
            pending = None
            if t is None:
                return
            if t in (b'Include', b'Import'):
                fn = next(toks)[1:-1].decode()
                p = self.resolve(fn)
                if os.path.exists(p):
                    self.parse(p)
                else:
                    self.missing.append(p)
            elif t == b'ObjectBegin':
                self.cur_object = next(toks)[1:-1].decode()
                self.objects.setdefault(self.cur_object, 0)
            elif t == b'ObjectEnd':
                self.cur_object = None
            elif t == b'ObjectInstance':
                name = next(toks)[1:-1].decode()
                self.instances += 1
                self.obj_instances[name] = self.obj_instances.get(name, 0) + 1
            elif t == b'Shape':
                stype = next(toks)[1:-1].decode()
                params, pending = self.read_params(toks)
                self.shape(stype, params)
            # all other directives: their arguments are skipped naturally

    def read_params(self, toks):
        """Read '"type name" value' pairs; return (dict, next token)."""
        params = {}
        while True:
            t = next(toks, None)
            if t is None or not (t[:1] == b'"' and b' ' in t.strip(b'"').strip()):
                return params, t
            decl = t[1:-1].split()
            ptype, pname = decl[0].decode(), decl[-1].decode()
            v = next(toks)
            if v == b'[':
                vals = []
                while True:
                    x = next(toks)
                    if x == b']':
                        break
                    vals.append(x)
            else:
                vals = [v]
            params[pname] = (ptype, vals)

    def add_tris(self, n, stype):
        self.shape_counts[stype] = self.shape_counts.get(stype, 0) + 1
        self.distinct_tris += n
        if self.cur_object is not None:
            self.objects[self.cur_object] += n
        else:
            self.world_tris += n

    def shape(self, stype, params):
        if stype == 'trianglemesh':
            if 'indices' in params:
                n = len(params['indices'][1]) // 3
            else:
                n = len(params['P'][1]) // 9   # 3 verts, 3 coords each
            self.add_tris(n, stype)
        elif stype == 'plymesh':
            fn = params['filename'][1][0][1:-1].decode()
            p = self.resolve(fn)
            if not os.path.exists(p):
                self.missing.append(p)
                self.add_tris(0, stype)
                return
            if p not in self.ply_cache:
                self.ply_cache[p] = ply_triangles(p)[0]
            self.plys_used.add(p)
            self.add_tris(self.ply_cache[p], stype)
        else:
            self.add_tris(0, stype)

    def report(self):
        inst_tris = self.world_tris + sum(
            c * self.objects.get(n, 0) for n, c in self.obj_instances.items())
        return {
            'scene': self.top,
            'files_parsed': len(self.files),
            'shape_statements': self.shape_counts,
            'distinct_triangles': self.distinct_tris,
            'non_instanced_triangles': self.world_tris,
            'object_definitions': len(self.objects),
            'triangles_in_object_definitions': sum(self.objects.values()),
            'instances': self.instances,
            'instanced_triangles_total': inst_tris,
            'ply_files_used': len(self.plys_used),
            'missing_files': sorted(set(self.missing)),
        }


def main():
    c = Counter(sys.argv[1])
    c.parse(c.top)
    r = c.report()
    if '--json' in sys.argv:
        print(json.dumps(r, indent=1))
    else:
        for k, v in r.items():
            print('%-32s %s' % (k, v))


if __name__ == '__main__':
    main()
