fn main() {
    vlaguard_build_support::emit_rpaths(&[vlaguard_build_support::NativeLib::Torch]);
}
