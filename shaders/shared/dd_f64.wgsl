// Extended precision `dd` as native f64 (adapters with SHADER_F64); same functions as the
// double-single snippet `dd_ds.wgsl`, so the refinement kernels compile either way.
alias dd = f64;

// Kept for the same kernel text as dd_ds.wgsl (native f64 needs no guard).
var<private> dd_one: f32;

fn dd_init(one: f32) {
    dd_one = one;
}

fn dd_zero() -> dd {
    return 0.0;
}

fn dd_add(a: dd, b: dd) -> dd {
    return a + b;
}

fn dd_neg(a: dd) -> dd {
    return -a;
}

fn dd_sub(a: dd, b: dd) -> dd {
    return a - b;
}

fn dd_mul(a: dd, b: dd) -> dd {
    return a * b;
}

fn dd_mul_f(a: dd, f: f32) -> dd {
    return a * f64(f);
}

fn dd_pow2(a: dd, s: f32) -> dd {
    return a * f64(s);
}

fn dd_from_f32(f: f32) -> dd {
    return f64(f);
}

fn dd_to_f32(a: dd) -> f32 {
    return f32(a);
}
