fn main() {
    use vlaguard_build_support::{emit_rpaths, NativeLib};
    emit_rpaths(&[NativeLib::Torch, NativeLib::Mujoco]);
}
