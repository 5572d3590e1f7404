//! Overhead-camera perception for VLAGuard Mesh: an observer turns its own
//! images (never ground truth) into evidence of where each gripper and object
//! is. Built out by the mesh issue; today it only fixes the crate boundary:
//! it depends on `vlaguard-protocol` and links neither libtorch nor MuJoCo.
