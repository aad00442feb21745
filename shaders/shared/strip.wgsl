// Helpers of the strip-sweeping grid kernels (grid_hessian.wgsl, grid_laplacian.wgsl).

// The 4 nodes left / right of each node of b, given the scalars left of b.x and right of b.w.
fn left(l: real, b: real4) -> real4 {
    return real4(l, b.xyz);
}

fn right(b: real4, r: real) -> real4 {
    return real4(b.yzw, r);
}

// Bits first .. first + 3 of `code`.
fn bits4(code: u32, first: u32) -> vec4<bool> {
    return (vec4<u32>(code) & (vec4<u32>(1u, 2u, 4u, 8u) << vec4<u32>(first))) != vec4<u32>(0u);
}
