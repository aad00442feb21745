// y = c0 y + c1 x (vector update of the multigrid PCG); y is not read when c0 = 0.
// #import mg_params

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<storage, read> x: array<real>;
@group(0) @binding(2) var<storage, read_write> y: array<real>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= params.n {
        return;
    }
    var o = params.c1 * x[i];
    if params.c0 != 0.0 {
        o = o + params.c0 * y[i];
    }
    y[i] = o;
}
