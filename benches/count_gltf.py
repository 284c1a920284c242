#!/usr/bin/env python3
"""Independent triangle / instance counter for glTF 2.0 (.gltf / .glb).

Usage: count_gltf.py FILE.gltf|FILE.glb [--trimesh] [--json]

Reads the glTF JSON only (accessor counts), so it does not depend on the
buffers being present; it also checks that every referenced buffer/image
URI exists and reports missing ones.
  * distinct triangles: sum over meshes (each mesh once) of primitive
    triangle counts (mode 4: n/3, mode 5/6: n-2; other modes: 0)
  * instances: mesh-node placements reachable from the scene(s) graph,
    each node's EXT_mesh_gpu_instancing count (accessor count) replacing 1
  * instanced triangles: sum over placements of the mesh's triangles
--trimesh additionally loads the file with trimesh as a cross-check
(trimesh flattens EXT_mesh_gpu_instancing as 1 placement per node).
"""
import json
import os
import struct
import sys


def load_json(path):
    with open(path, 'rb') as f:
        data = f.read()
    if data[:4] == b'glTF':
        length = struct.unpack_from('<I', data, 12)[0]
        assert data[16:20] == b'JSON'
        return json.loads(data[20:20 + length]), True, len(data)
    return json.loads(data), False, len(data)


def prim_tris(gltf, prim):
    mode = prim.get('mode', 4)
    acc = gltf['accessors']
    if 'indices' in prim:
        n = acc[prim['indices']]['count']
    else:
        n = acc[prim['attributes']['POSITION']]['count']
    if mode == 4:
        return n // 3
    if mode in (5, 6):
        return max(n - 2, 0)
    return 0


def count(path):
    gltf, is_glb, size = load_json(path)
    base = os.path.dirname(os.path.abspath(path))
    meshes = gltf.get('meshes', [])
    mesh_tris = [sum(prim_tris(gltf, p) for p in m.get('primitives', []))
                 for m in meshes]
    nodes = gltf.get('nodes', [])
    scenes = gltf.get('scenes', [])
    if 'scene' in gltf:
        roots = scenes[gltf['scene']].get('nodes', [])
    elif scenes:
        roots = scenes[0].get('nodes', [])
    else:  # no scene: treat parentless nodes as roots
        children = {c for n in nodes for c in n.get('children', [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    placements = 0
    gpu_inst_nodes = 0
    inst_tris = 0
    mesh_nodes = 0
    used_meshes = set()
    stack = list(roots)
    visited = 0
    while stack:
        i = stack.pop()
        visited += 1
        n = nodes[i]
        if 'mesh' in n:
            mesh_nodes += 1
            k = 1
            ext = n.get('extensions', {}).get('EXT_mesh_gpu_instancing')
            if ext:
                a = next(iter(ext['attributes'].values()))
                k = gltf['accessors'][a]['count']
                gpu_inst_nodes += 1
            placements += k
            inst_tris += k * mesh_tris[n['mesh']]
            used_meshes.add(n['mesh'])
        stack.extend(n.get('children', []))
    missing = []
    for b in gltf.get('buffers', []):
        uri = b.get('uri')
        if uri and not uri.startswith('data:'):
            p = os.path.join(base, uri.replace('%20', ' '))
            if not os.path.exists(p):
                missing.append(uri)
            else:
                with open(p, 'rb') as f:
                    head = f.read(64)
                if head.startswith(b'version https://git-lfs'):
                    missing.append(uri + ' (LFS pointer)')
    for im in gltf.get('images', []):
        uri = im.get('uri')
        if uri and not uri.startswith('data:'):
            p = os.path.join(base, uri.replace('%20', ' '))
            if not os.path.exists(p):
                missing.append(uri)
    return {
        'file': path,
        'container': 'glb' if is_glb else 'gltf',
        'file_bytes': size,
        'extensionsUsed': gltf.get('extensionsUsed', []),
        'extensionsRequired': gltf.get('extensionsRequired', []),
        'meshes': len(meshes),
        'primitives': sum(len(m.get('primitives', [])) for m in meshes),
        'distinct_triangles_all_meshes': sum(mesh_tris),
        'distinct_triangles_used_meshes': sum(mesh_tris[m] for m in used_meshes),
        'nodes': len(nodes),
        'nodes_visited_from_scene': visited,
        'mesh_nodes': mesh_nodes,
        'gpu_instancing_nodes': gpu_inst_nodes,
        'instances': placements,
        'instanced_triangles_total': inst_tris,
        'missing_or_lfs': missing,
    }


def trimesh_check(path):
    import trimesh
    sc = trimesh.load(path, force='scene')
    distinct = sum(len(g.faces) for g in sc.geometry.values()
                   if hasattr(g, 'faces'))
    nodes = sc.graph.nodes_geometry
    inst = 0
    for n in nodes:
        _, g = sc.graph[n]
        inst += len(sc.geometry[g].faces)
    return {'trimesh_geometries': len(sc.geometry),
            'trimesh_distinct_triangles': distinct,
            'trimesh_placements': len(nodes),
            'trimesh_instanced_triangles': inst}


def main():
    r = count(sys.argv[1])
    if '--trimesh' in sys.argv:
        try:
            r.update(trimesh_check(sys.argv[1]))
        except Exception as e:  # noqa
            r['trimesh_error'] = repr(e)
    if '--json' in sys.argv:
        print(json.dumps(r, indent=1))
    else:
        for k, v in r.items():
            print('%-32s %s' % (k, v))


if __name__ == '__main__':
    main()
