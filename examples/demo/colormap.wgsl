// Colour-maps a scalar grid texture (r: value, g: 1 inside the domain) with isolines.
// Drawn as a full-viewport triangle inside an egui paint callback (the viewport is the pane).

struct Params {
    // value range mapped onto viridis
    vmin: f32,
    vmax: f32,
    // number of isoline steps over the range
    steps: f32,
    // 1 when the render target is sRGB (the shader then outputs linear colour)
    srgb_target: f32,
    // grid size (cols, rows)
    size: vec2<f32>,
    _pad: vec2<f32>,
};

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var field: texture_2d<f32>;

struct VsOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VsOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var out: VsOut;
    out.pos = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    out.uv = vec2<f32>(x, y);
    return out;
}

// Polynomial fit of matplotlib's viridis (sRGB).
fn viridis(t_in: f32) -> vec3<f32> {
    let t = clamp(t_in, 0.0, 1.0);
    let c0 = vec3<f32>(0.2777273272234177, 0.005407344544966578, 0.3340998053353061);
    let c1 = vec3<f32>(0.1050930431085774, 1.404613529898575, 1.384590162594685);
    let c2 = vec3<f32>(-0.3308618287255563, 0.214847559468213, 0.09509516302823659);
    let c3 = vec3<f32>(-4.634230498983486, -5.799100973351585, -19.33244095627987);
    let c4 = vec3<f32>(6.228269936347081, 14.17993336680509, 56.69055260068105);
    let c5 = vec3<f32>(4.776384997670288, -13.74514537774601, -65.35303263337234);
    let c6 = vec3<f32>(-5.435455855934631, 4.645852612178535, 26.3124352495832);
    return c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * (c5 + t * c6)))));
}

fn srgb_to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

fn texel(c: i32, r: i32) -> vec2<f32> {
    let s = vec2<i32>(params.size);
    let cc = clamp(c, 0, s.x - 1);
    let rr = clamp(r, 0, s.y - 1);
    return textureLoad(field, vec2<i32>(cc, rr), 0).rg;
}

@fragment
fn fs_main(in: VsOut) -> @location(0) vec4<f32> {
    // Node coordinates: node (c, r) sits at the centre of cell (c, r) of the pane.
    let p = in.uv * params.size - vec2<f32>(0.5);
    let p0 = floor(p);
    let f = p - p0;
    let c0 = i32(p0.x);
    let r0 = i32(p0.y);
    let a = texel(c0, r0);
    let b = texel(c0 + 1, r0);
    let c = texel(c0, r0 + 1);
    let d = texel(c0 + 1, r0 + 1);
    let w = vec4<f32>((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    let m = vec4<f32>(a.y, b.y, c.y, d.y);
    let wm = w * m;
    let coverage = wm.x + wm.y + wm.z + wm.w;
    let nearest = texel(i32(round(p.x)), i32(round(p.y)));
    // Bilinear over the inside nodes only, so values outside never leak in.
    let v = (wm.x * a.x + wm.y * b.x + wm.z * c.x + wm.w * d.x) / max(coverage, 1e-6);
    if (nearest.y < 0.5 || coverage < 1e-4) {
        discard;
    }
    let span = max(params.vmax - params.vmin, 1e-12);
    let t = (v - params.vmin) / span;
    var rgb = viridis(t);
    if (params.steps >= 2.0) {
        let s = t * params.steps;
        let fw = max(fwidth(s), 1e-6);
        let dist = min(fract(s), 1.0 - fract(s)) / fw;
        let line = 1.0 - smoothstep(0.4, 1.4, dist);
        rgb = mix(rgb, rgb * 0.25, line * 0.85);
    }
    if (params.srgb_target > 0.5) {
        rgb = srgb_to_linear(rgb);
    }
    return vec4<f32>(rgb, 1.0);
}
