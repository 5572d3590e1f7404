//! Cross-verification for VLAGuard Mesh: fuses observers' evidence
//! Byzantine-robustly and checks each robot's intent and attention against it.
//! Built out by the mesh issue; today it only fixes the crate boundary: it
//! depends on `vlaguard-protocol` and links neither libtorch nor MuJoCo.
