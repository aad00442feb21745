//! Every `.wgsl` kernel parsed and validated by naga in both precisions, and the host uniform
//! structs checked against the layouts naga computes for the WGSL structs.

use glatt_gpu::layout::{Params, Stream};
use glatt_gpu::shaders::{self, Real, ALL_KERNELS};
use std::collections::BTreeSet;

/// The multigrid kernels (f64, or f32 where the adapter has no SHADER_F64).
const MG_KERNELS: [shaders::KernelSource; 7] = [
    shaders::MG_SMOOTH,
    shaders::MG_BLOCK,
    shaders::MG_WINDOW,
    shaders::MG_TRANSFER,
    shaders::MG_SPMV,
    shaders::MG_AXPY,
    shaders::MG_DOT,
];

fn validate(name: &str, text: &str) -> (naga::Module, naga::valid::ModuleInfo) {
    let module = naga::front::wgsl::parse_str(text).unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(text)));
    let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
    let info = v
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(text)));
    (module, info)
}

#[test]
fn every_kernel_validates_in_both_precisions() {
    for k in ALL_KERNELS {
        for real in [Real::F64, Real::F32] {
            let text = shaders::compose(&k, real).expect("imports resolve");
            let (module, _) = validate(k.name, &text);
            assert!(
                module.entry_points.iter().any(|e| e.name == "main"),
                "{}: no entry point main",
                k.name
            );
        }
    }
}

#[test]
fn every_wgsl_file_is_a_listed_kernel_or_snippet() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shaders");
    let on_disk: BTreeSet<String> = std::fs::read_dir(dir)
        .expect("shaders dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    let listed: BTreeSet<String> = ALL_KERNELS.iter().map(|k| format!("{}.wgsl", k.name)).collect();
    assert_eq!(on_disk, listed, "shaders/*.wgsl and ALL_KERNELS differ");
    // Each kernel file on disk is the one compiled in.
    for k in ALL_KERNELS {
        let text = std::fs::read_to_string(format!("{dir}/{}.wgsl", k.name)).expect("read");
        assert_eq!(text, k.text, "{} differs from the embedded copy", k.name);
    }
}

#[test]
fn f64_kernels_need_the_float64_capability() {
    let text = shaders::compose(&shaders::PCG_UPDATE, Real::F64).expect("compose");
    let module = naga::front::wgsl::parse_str(&text).expect("parse");
    let mut v = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all() - naga::valid::Capabilities::FLOAT64,
    );
    assert!(v.validate(&module).is_err(), "f64 kernel validated without FLOAT64");
}

#[test]
fn unknown_import_is_an_error() {
    let bad = shaders::KernelSource {
        name: "bad",
        text: "// #import nothing\n",
        generic: true,
    };
    assert!(shaders::compose(&bad, Real::F32).is_err());
}

/// (member name, offset) of struct `name` as naga lays it out, and its size.
fn naga_layout(module: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    for (h, ty) in module.types.iter() {
        if ty.name.as_deref() == Some(name) {
            if let naga::TypeInner::Struct { members, span } = &ty.inner {
                let m = members
                    .iter()
                    .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                    .collect();
                assert_eq!(layouter[h].size, *span);
                return (m, *span);
            }
        }
    }
    panic!("struct {name} not found");
}

#[test]
fn host_uniform_structs_match_wgsl_layouts() {
    for real in [Real::F64, Real::F32] {
        let text = shaders::compose(&shaders::PCG_UPDATE, real).expect("compose");
        let (module, _) = validate("pcg_update", &text);
        let (members, size) = naga_layout(&module, "Params");
        assert_eq!(size as usize, std::mem::size_of::<Params>());
        let host = [
            ("n", std::mem::offset_of!(Params, n)),
            ("n_pad", std::mem::offset_of!(Params, n_pad)),
            ("nrhs", std::mem::offset_of!(Params, nrhs)),
            ("rows", std::mem::offset_of!(Params, rows)),
            ("cols", std::mem::offset_of!(Params, cols)),
            ("flags", std::mem::offset_of!(Params, flags)),
            ("op_groups", std::mem::offset_of!(Params, op_groups)),
            ("vec_groups", std::mem::offset_of!(Params, vec_groups)),
            ("partial_stride", std::mem::offset_of!(Params, partial_stride)),
            ("stride4", std::mem::offset_of!(Params, stride4)),
            ("strips", std::mem::offset_of!(Params, strips)),
            ("sweep", std::mem::offset_of!(Params, sweep)),
        ];
        assert_eq!(members.len(), host.len());
        for ((wn, wo), (hn, ho)) in members.iter().zip(host) {
            assert_eq!((wn.as_str(), *wo as usize), (hn, ho));
        }
    }
    for k in [shaders::STREAM_VEC4, shaders::STREAM_SCALAR] {
        let text = shaders::compose(&k, Real::F32).expect("compose");
        let (module, _) = validate(k.name, &text);
        let (members, size) = naga_layout(&module, "Stream");
        assert_eq!(size as usize, std::mem::size_of::<Stream>());
        let host = [
            ("len", std::mem::offset_of!(Stream, len)),
            ("pad0", std::mem::offset_of!(Stream, pad0)),
            ("pad1", std::mem::offset_of!(Stream, pad1)),
            ("pad2", std::mem::offset_of!(Stream, pad2)),
        ];
        assert_eq!(members.len(), host.len(), "{}", k.name);
        for ((wn, wo), (hn, ho)) in members.iter().zip(host) {
            assert_eq!((wn.as_str(), *wo as usize), (hn, ho), "{}", k.name);
        }
    }
}

/// The value of the `u32` constant `name` of `module`.
fn constant(module: &naga::Module, name: &str) -> u32 {
    let (_, c) = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("constant {name} not found"));
    match module.global_expressions[c.init] {
        naga::Expression::Literal(naga::Literal::U32(v)) => v,
        ref e => panic!("{name}: unexpected initializer {e:?}"),
    }
}

#[test]
fn host_constants_match_wgsl_constants() {
    use glatt_gpu::layout as l;
    // Sizes, slots and flags the host relies on when it builds work lists, dispatches, reads the
    // scalars and status words back (the CPU twin indexes them by these) and uploads index grids.
    let text = shaders::compose(&shaders::PCG_UPDATE, Real::F32).expect("compose");
    let (module, _) = validate("pcg_update", &text);
    let value = |name: &str| constant(&module, name);
    assert_eq!(value("WG"), l::WG);
    assert_eq!(value("UPDATE_CHUNK"), l::UPDATE_CHUNK);
    assert_eq!(value("S_STRIDE") as usize, l::S_STRIDE);
    assert_eq!(value("T_STRIDE") as usize, l::T_STRIDE);
    for (name, host) in [
        ("S_RZ", l::S_RZ),
        ("S_ALPHA", l::S_ALPHA),
        ("S_BETA", l::S_BETA),
        ("S_RR", l::S_RR),
        ("S_TARGET", l::S_TARGET),
        ("S_PQ", l::S_PQ),
        ("T_ACTIVE", l::T_ACTIVE),
        ("T_ITERS", l::T_ITERS),
        ("T_BREAKDOWN", l::T_BREAKDOWN),
    ] {
        assert_eq!(value(name) as usize, host, "{name}");
    }
    assert_eq!(value("OUTSIDE"), l::OUTSIDE);
    assert_eq!(value("FIXED_BIT"), l::FIXED_BIT);
    let text = shaders::compose(&shaders::MG_SMOOTH, Real::F64).expect("compose");
    let (module, _) = validate("mg_smooth", &text);
    assert_eq!(constant(&module, "MG_WG"), l::MG_WG);
    // The multigrid kernels' workgroup size is MG_WG.
    for k in MG_KERNELS {
        let text = shaders::compose(&k, Real::F64).expect("compose");
        let (module, _) = validate(k.name, &text);
        let main = module.entry_points.iter().find(|e| e.name == "main").expect("main");
        let wg = if ["mg_block", "mg_transfer", "mg_window"].contains(&k.name) {
            l::MG_BLOCK_WG
        } else {
            l::MG_WG
        };
        assert_eq!(main.workgroup_size, [wg, 1, 1], "{}", k.name);
    }
}

#[test]
fn f32_kernels_validate_without_the_float64_capability() {
    // The path for adapters without SHADER_F64: every kernel composed for f32 (double-single
    // where it refines; the multigrid V-cycle's kernels too) must not use f64.
    for k in ALL_KERNELS {
        let text = shaders::compose(&k, Real::F32).expect("compose");
        let module =
            naga::front::wgsl::parse_str(&text).unwrap_or_else(|e| panic!("{}: {}", k.name, e.emit_to_string(&text)));
        let mut v = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::all() - naga::valid::Capabilities::FLOAT64,
        );
        v.validate(&module)
            .unwrap_or_else(|e| panic!("{} uses f64 in its f32 form: {}", k.name, e.emit_to_string(&text)));
    }
}

#[test]
fn refinement_structs_match_the_host_layout() {
    use glatt_gpu::layout::Refine;
    for real in [Real::F64, Real::F32] {
        for k in [shaders::REFINE_GRID, shaders::REFINE_CSR, shaders::REFINE_UPDATE] {
            let text = shaders::compose(&k, real).expect("compose");
            let (module, _) = validate(k.name, &text);
            let (members, size) = naga_layout(&module, "Refine");
            assert_eq!(size as usize, std::mem::size_of::<Refine>());
            let host = [
                ("n", std::mem::offset_of!(Refine, n)),
                ("n_pad", std::mem::offset_of!(Refine, n_pad)),
                ("stride4", std::mem::offset_of!(Refine, stride4)),
                ("strips", std::mem::offset_of!(Refine, strips)),
                ("groups", std::mem::offset_of!(Refine, groups)),
                ("one_bits", std::mem::offset_of!(Refine, one_bits)),
                ("pad1", std::mem::offset_of!(Refine, pad1)),
                ("pad2", std::mem::offset_of!(Refine, pad2)),
            ];
            assert_eq!(members.len(), host.len(), "{}", k.name);
            for ((wn, wo), (hn, ho)) in members.iter().zip(host) {
                assert_eq!((wn.as_str(), *wo as usize), (hn, ho));
            }
            // Per right-hand side coefficients: c (8 bytes), sb at 8, f at 12 (glatt_gpu::refine::RHS_COEF_BYTES).
            let (members, size) = naga_layout(&module, "RhsCoef");
            assert_eq!(size as usize, glatt_gpu::refine::RHS_COEF_BYTES);
            let offsets: Vec<u32> = members.iter().map(|m| m.1).collect();
            assert_eq!(offsets, [0, 8, 12], "{}", k.name);
        }
        // The double-single type is an f32 pair, the f64 one a scalar: both 8 bytes per value.
        let text = shaders::compose(&shaders::REFINE_CSR, real).expect("compose");
        assert_eq!(text.contains("alias dd = vec2<f32>;"), real == Real::F32);
    }
}

#[test]
fn multigrid_struct_matches_the_host_layout() {
    use glatt_gpu::layout::{MgParams, MgParams32};
    for real in [Real::F64, Real::F32] {
        for k in MG_KERNELS {
            let text = shaders::compose(&k, real).expect("compose");
            let (module, _) = validate(k.name, &text);
            let (members, size) = naga_layout(&module, "MgParams");
            let host: [(&str, usize); 8] = match real {
                Real::F64 => [
                    ("n", std::mem::offset_of!(MgParams, n)),
                    ("flags", std::mem::offset_of!(MgParams, flags)),
                    ("list", std::mem::offset_of!(MgParams, list)),
                    ("pad1", std::mem::offset_of!(MgParams, pad1)),
                    ("c0", std::mem::offset_of!(MgParams, c0)),
                    ("c1", std::mem::offset_of!(MgParams, c1)),
                    ("c2", std::mem::offset_of!(MgParams, c2)),
                    ("c3", std::mem::offset_of!(MgParams, c3)),
                ],
                Real::F32 => [
                    ("n", std::mem::offset_of!(MgParams32, n)),
                    ("flags", std::mem::offset_of!(MgParams32, flags)),
                    ("list", std::mem::offset_of!(MgParams32, list)),
                    ("pad1", std::mem::offset_of!(MgParams32, pad1)),
                    ("c0", std::mem::offset_of!(MgParams32, c0)),
                    ("c1", std::mem::offset_of!(MgParams32, c1)),
                    ("c2", std::mem::offset_of!(MgParams32, c2)),
                    ("c3", std::mem::offset_of!(MgParams32, c3)),
                ],
            };
            // The bytes the host writes have the size of the composed struct.
            assert_eq!(size as usize, MgParams::default().bytes(real).len(), "{}", k.name);
            assert_eq!(members.len(), host.len());
            for ((wn, wo), (hn, ho)) in members.iter().zip(host) {
                assert_eq!((wn.as_str(), *wo as usize), (hn, ho), "{} {real:?}", k.name);
            }
            assert_eq!(constant(&module, "MG_X_ZERO"), glatt_gpu::layout::MG_X_ZERO);
            assert_eq!(constant(&module, "MG_DIAG"), glatt_gpu::layout::MG_DIAG);
            assert_eq!(constant(&module, "MG_STENCIL"), glatt_gpu::layout::MG_STENCIL);
            assert_eq!(constant(&module, "MG_IRREGULAR"), glatt_gpu::layout::MG_IRREGULAR);
            assert_eq!(constant(&module, "MG_ROW_LIST"), glatt_gpu::layout::MG_ROW_LIST);
        }
        // The block kernel's stencil uniform: what glatt_gpu::block::BlockForm::uniform_bytes writes.
        let text = shaders::compose(&shaders::MG_BLOCK, real).expect("compose");
        let (module, _) = validate("mg_block", &text);
        let (members, size) = naga_layout(&module, "MgBlock");
        let v4 = 4 * real.size() as u32;
        let header = glatt_gpu::layout::MG_BLOCK_HEADER as u32;
        let names: Vec<&str> = members.iter().map(|m| m.0.as_str()).collect();
        assert_eq!(names, ["count", "width4", "rows", "radius", "masks", "dinv", "coef"]);
        let offsets: Vec<u32> = members.iter().map(|m| m.1).collect();
        assert_eq!(offsets, [0, 4, 8, 12, 16, header, header + v4], "{real:?}");
        let coefs = glatt_gpu::layout::MG_BLOCK_COEFS as u32;
        assert_eq!(size, header + v4 * (1 + coefs));
        assert_eq!(size as usize, glatt_gpu::block::uniform_len(real));
        // The window kernel's uniform: what BlockForm::window_uniform_bytes writes.
        let text = shaders::compose(&shaders::MG_WINDOW, real).expect("compose");
        let (module, _) = validate("mg_window", &text);
        let (members, size) = naga_layout(&module, "MgWindow");
        let names: Vec<&str> = members.iter().map(|m| m.0.as_str()).collect();
        assert_eq!(
            names,
            ["count", "width4", "rows", "radius", "len4", "pad0", "pad1", "pad2", "masks"]
        );
        let offsets: Vec<u32> = members.iter().map(|m| m.1).collect();
        assert_eq!(offsets, [0, 4, 8, 12, 16, 20, 24, 28, 32]);
        assert_eq!(size as usize, glatt_gpu::layout::MG_WINDOW_BYTES);
        let text = shaders::compose(&shaders::MG_TRANSFER, real).expect("compose");
        let (module, _) = validate("mg_transfer", &text);
        let (members, size) = naga_layout(&module, "MgTransfer");
        let names: Vec<&str> = members.iter().map(|m| m.0.as_str()).collect();
        assert_eq!(
            names,
            [
                "count",
                "mode",
                "fine_width4",
                "coarse_width4",
                "shift",
                "linear",
                "pad1",
                "pad2"
            ]
        );
        let offsets: Vec<u32> = members.iter().map(|m| m.1).collect();
        assert_eq!(offsets, [0, 4, 8, 12, 16, 20, 24, 28]);
        assert_eq!(size as usize, glatt_gpu::block::TRANSFER_UNIFORM_BYTES);
    }
}
