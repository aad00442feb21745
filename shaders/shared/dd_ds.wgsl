// Extended precision `dd` as emulated double-single: an unevaluated f32 pair (x = hi, y = lo,
// |lo| <= ulp(hi) / 2), about 48 significant bits. Error-free transformations: TwoSum (Knuth),
// FastTwoSum (Dekker), TwoProd by Dekker's product of Veltkamp halves. The f64 twin of this snippet is `dd_f64.wgsl`.
alias dd = vec2<f32>;

// 1.0, loaded at run time (`dd_init`): the error terms multiply by it so that a compiler that
// treats f32 arithmetic as associative (Mesa's NIR folds (a + b) - a to b unless an operation is
// marked exact, and WGSL cannot mark it) cannot cancel them away.
var<private> dd_one: f32;

fn dd_init(one: f32) {
    dd_one = one;
}

fn dd_zero() -> dd {
    return dd(0.0, 0.0);
}

// s + e = a + b exactly.
fn two_sum(a: f32, b: f32) -> vec2<f32> {
    let s = a + b;
    let bb = s * dd_one - a;
    let e = (a - (s * dd_one - bb)) + (b - bb);
    return vec2<f32>(s, e);
}

// s + e = a + b exactly when |a| >= |b|.
fn fast_two_sum(a: f32, b: f32) -> vec2<f32> {
    let s = a + b;
    return vec2<f32>(s, b - (s * dd_one - a));
}

// hi + lo = a with hi holding the upper 12 bits (Veltkamp, 4097 = 2^12 + 1).
fn split(a: f32) -> vec2<f32> {
    let t = 4097.0 * a;
    let hi = t - (t * dd_one - a);
    return vec2<f32>(hi, a - hi);
}

// p + e = a b exactly (Dekker). Not fma(a, b, -p): WGSL lets fma round twice (lavapipe does), so it
// is no error-free product there.
fn two_prod(a: f32, b: f32) -> vec2<f32> {
    let p = a * b;
    let x = split(a);
    let y = split(b);
    let e = ((x.x * y.x - p) + x.x * y.y + x.y * y.x) + x.y * y.y;
    return vec2<f32>(p, e);
}

fn dd_add(a: dd, b: dd) -> dd {
    let s = two_sum(a.x, b.x);
    let t = two_sum(a.y, b.y);
    var u = fast_two_sum(s.x, s.y + t.x);
    return fast_two_sum(u.x, u.y + t.y);
}

fn dd_neg(a: dd) -> dd {
    return -a;
}

fn dd_sub(a: dd, b: dd) -> dd {
    return dd_add(a, -b);
}

fn dd_mul(a: dd, b: dd) -> dd {
    let p = two_prod(a.x, b.x);
    return fast_two_sum(p.x, p.y + (a.x * b.y + a.y * b.x));
}

// a f for an f32 f.
fn dd_mul_f(a: dd, f: f32) -> dd {
    let p = two_prod(a.x, f);
    return fast_two_sum(p.x, p.y + a.y * f);
}

// a 2^k for small integer powers of two (exact): a * 2, a * 0.5, a * 0.25.
fn dd_pow2(a: dd, s: f32) -> dd {
    return a * s;
}

fn dd_from_f32(f: f32) -> dd {
    return dd(f, 0.0);
}

// The nearest f32 (to within the rounding of hi + lo).
fn dd_to_f32(a: dd) -> f32 {
    return a.x + a.y;
}
