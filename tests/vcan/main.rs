//! vcan tests: run through a real Linux CAN stack, natively where the kernel has CAN, else each
//! case in a throw-away QEMU micro-VM (see tests/vm/README.md and harness.rs).

mod bus;
mod can_layer;
mod ecu;
mod harness;
mod replay;
mod scenario;
mod service;
mod smoke;
mod trust;

fn main() {
    harness::main(&[
        smoke::cases(),
        can_layer::cases(),
        ecu::cases(),
        service::cases(),
        replay::cases(),
        scenario::cases(),
        bus::cases(),
        trust::cases(),
    ]);
}
