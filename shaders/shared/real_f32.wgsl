// Precision prelude for the f32 kernels (inner solver of the f32 + f64-refinement path).
alias real = f32;
alias real2 = vec2<f32>;
alias real4 = vec4<f32>;
