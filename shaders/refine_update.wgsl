// Vector steps of the f32 + refinement path around the f32 inner solve, per right-hand side z
// (coefficients `rc[z]`), over the whole device vector (positions outside the unknowns hold 0):
// STEP 0 writes the inner solver's f32 right-hand side r = f rd from the residual rd of
// refine_grid / refine_csr (f = 1 / ||rd||); STEP 1 adds the inner solution d to the
// extended-precision iterate, x += c d (x in `dd`: f64 or double-single).
// CPU twin: `glatt_gpu::refine::update` (f64).
// #import dd
// #import refine

@group(0) @binding(0) var<uniform> rp: Refine;
@group(0) @binding(1) var<storage, read_write> xd: array<dd>;
@group(0) @binding(3) var<storage, read> rd: array<dd>;
@group(0) @binding(5) var<storage, read> rc: array<RhsCoef>;
@group(0) @binding(10) var<storage, read> d: array<f32>;
@group(0) @binding(11) var<storage, read_write> r: array<f32>;

override STEP: u32 = 0u;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if i >= rp.n_pad {
        return;
    }
    dd_init(bitcast<f32>(rp.one_bits));
    let z = gid.z;
    let e = z * rp.n_pad + i;
    if STEP == 0u {
        r[e] = dd_to_f32(dd_mul_f(rd[e], rc[z].f));
    } else {
        xd[e] = dd_add(xd[e], dd_mul_f(rc[z].c, d[e]));
    }
}
