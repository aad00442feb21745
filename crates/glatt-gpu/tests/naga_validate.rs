//! Every `.wgsl` kernel parsed and validated by naga in both precisions, and the host uniform
//! structs checked against the layouts naga computes for the WGSL structs.

use glatt_gpu::layout::{Params, Stream};
use glatt_gpu::shaders::{self, Real, ALL_KERNELS};
use std::collections::BTreeSet;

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
        assert_eq!(
            members[0],
            ("len".to_string(), std::mem::offset_of!(Stream, len) as u32)
        );
        assert_eq!(members.len(), 4);
    }
}

#[test]
fn host_constants_match_wgsl_constants() {
    // Sizes the host relies on when it builds work lists and dispatches.
    let text = shaders::compose(&shaders::PCG_UPDATE, Real::F32).expect("compose");
    let (module, _) = validate("pcg_update", &text);
    let value = |name: &str| -> u32 {
        let (_, c) = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("constant {name} not found"));
        match module.global_expressions[c.init] {
            naga::Expression::Literal(naga::Literal::U32(v)) => v,
            ref e => panic!("{name}: unexpected initializer {e:?}"),
        }
    };
    assert_eq!(value("WG"), glatt_gpu::layout::WG);
    assert_eq!(value("UPDATE_CHUNK"), glatt_gpu::layout::UPDATE_CHUNK);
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
            ];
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
    use glatt_gpu::layout::MgParams;
    for k in [shaders::MG_SMOOTH, shaders::MG_SPMV, shaders::MG_AXPY, shaders::MG_DOT] {
        let text = shaders::compose(&k, Real::F64).expect("compose");
        let (module, _) = validate(k.name, &text);
        let (members, size) = naga_layout(&module, "MgParams");
        assert_eq!(size as usize, std::mem::size_of::<MgParams>(), "{}", k.name);
        let host = [
            ("n", std::mem::offset_of!(MgParams, n)),
            ("flags", std::mem::offset_of!(MgParams, flags)),
            ("pad0", std::mem::offset_of!(MgParams, pad0)),
            ("pad1", std::mem::offset_of!(MgParams, pad1)),
            ("c0", std::mem::offset_of!(MgParams, c0)),
            ("c1", std::mem::offset_of!(MgParams, c1)),
            ("c2", std::mem::offset_of!(MgParams, c2)),
            ("c3", std::mem::offset_of!(MgParams, c3)),
        ];
        assert_eq!(members.len(), host.len());
        for ((wn, wo), (hn, ho)) in members.iter().zip(host) {
            assert_eq!((wn.as_str(), *wo as usize), (hn, ho), "{}", k.name);
        }
        let flag = |name: &str| -> u32 {
            let (_, c) = module
                .constants
                .iter()
                .find(|(_, c)| c.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("constant {name} not found"));
            match module.global_expressions[c.init] {
                naga::Expression::Literal(naga::Literal::U32(v)) => v,
                ref e => panic!("{name}: unexpected initializer {e:?}"),
            }
        };
        assert_eq!(flag("MG_X_ZERO"), glatt_gpu::layout::MG_X_ZERO);
        assert_eq!(flag("MG_DIAG"), glatt_gpu::layout::MG_DIAG);
    }
}
