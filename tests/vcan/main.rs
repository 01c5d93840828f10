//! vcan tests: run through a real Linux CAN stack (natively where the kernel has CAN, else in a
//! throw-away QEMU micro-VM). Skeleton: the harness is filled by the vcan-harness work.

fn main() {
    let args = libtest_mimic::Arguments::from_args();
    libtest_mimic::run(&args, Vec::new()).exit();
}
