// Counter-based noise on its own (the sampler draws it inside ddim.wgsl): the raw
// Philox4x32-10 words and the Box-Muller normals of one stream, for parity tests and for
// any kernel that wants reproducible noise. Layout "noise" in src/gpu/pipelines.rs.
//!include math.wgsl

struct NoiseParams {
    seed: vec2<u32>,    // (lo, hi)
    stream: vec2<u32>,  // (lo, hi)
    n: u32,             // elements to write (normals) or blocks (raw)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read_write> out_f: array<f32>;   // (n) normals
@group(0) @binding(1) var<storage, read_write> out_u: array<u32>;   // (4 n) raw words
@group(0) @binding(2) var<uniform> np: NoiseParams;  // uniform NoiseParams (struct above)

// One invocation per block: out_u[4 b .. 4 b + 4] = philox4x32([b, 0, stream], seed).
@compute @workgroup_size(64)
fn philox_raw(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = flat_index(gid, nwg);
    if (b >= np.n) {
        return;
    }
    let r = philox4x32(vec4<u32>(b, 0u, np.stream.x, np.stream.y), np.seed);
    out_u[4u * b] = r.x;
    out_u[4u * b + 1u] = r.y;
    out_u[4u * b + 2u] = r.z;
    out_u[4u * b + 3u] = r.w;
}

// One invocation per block: out_f[0..n] = NoiseStream::new(seed, stream).fill(n).
@compute @workgroup_size(64)
fn fill_normal(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = flat_index(gid, nwg);
    if (4u * b >= np.n) {
        return;
    }
    let z = normals4(np.seed, np.stream, b);
    for (var c = 0u; c < 4u; c = c + 1u) {
        let i = 4u * b + c;
        if (i < np.n) {
            out_f[i] = z[c];
        }
    }
}
