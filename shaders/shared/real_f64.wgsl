// Precision prelude for the f64 kernels (adapters with SHADER_F64).
// Every kernel is written against `real` / `real4` and compiled once per precision.
alias real = f64;
alias real2 = vec2<f64>;
alias real4 = vec4<f64>;
