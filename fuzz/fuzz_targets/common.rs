//! Shared by the targets: whatever parsed must validate or fail cleanly, and a valid mesh must
//! assemble every operator without panicking.

use glatt_core::{Discretization, Energy, MassType};
use glatt_io::mesh::{glb_bytes, GlbOptions, LoadedMesh, MeshIoError};

pub fn exercise(result: Result<LoadedMesh, MeshIoError>) {
    let Ok(loaded) = result else { return };
    let _ = loaded.is_planar();
    let Ok(mesh) = loaded.to_trimesh() else { return };
    if mesh.num_faces() > 20_000 {
        return;
    }
    let _ = mesh.grad();
    let _ = mesh.cotmatrix();
    let _ = mesh.massmatrix(MassType::Barycentric);
    let _ = mesh.fem_hessian();
    for e in Energy::ALL {
        let _ = mesh.energy_matrix(e);
    }
    let _ = mesh.boundary_components();
    let values: Vec<f64> = loaded.positions.iter().map(|p| p[0] - p[1] * p[2]).collect();
    let _ = glb_bytes(&loaded.positions, &loaded.faces, &values, &GlbOptions::default());
}
