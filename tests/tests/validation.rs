//! The validation layer is really on in tests, and its messages really reach
//! the device's log (so a test that breaks a Vulkan rule fails): provoke a
//! known error through raw ash and check it is caught, then clear it.

use flexblock_engine::ash::vk;
use flexblock_engine::{Device, DeviceOptions, Validation};

#[test]
fn validation_layer_catches_a_broken_rule() {
    let opts = DeviceOptions::for_tests();
    if opts.validation == Validation::Off {
        // FLEXBLOCK_VALIDATION=0 was set on purpose: nothing to check.
        eprintln!("validation switched off by FLEXBLOCK_VALIDATION=0");
        return;
    }
    let device = Device::new(&opts).expect("device");
    assert!(device.info().validation, "validation must be on in tests");
    println!(
        "device: {} ({}), validation on",
        device.info().name,
        device.info().kind
    );
    assert!(device.validation_messages().is_empty());
    // VUID-VkBufferCreateInfo-size-00912: size must be greater than 0.
    let info = vk::BufferCreateInfo::default()
        .size(0)
        .usage(vk::BufferUsageFlags::STORAGE_BUFFER);
    // SAFETY: deliberately invalid create info; the result is destroyed if any.
    unsafe {
        if let Ok(b) = device.raw.create_buffer(&info, None) {
            device.raw.destroy_buffer(b, None);
        }
    }
    assert_eq!(
        device.message_counts().validation,
        1,
        "the messenger counts it"
    );
    let msgs = device.take_validation_messages();
    println!(
        "caught: {}",
        msgs.first().map(String::as_str).unwrap_or("nothing")
    );
    assert!(
        msgs.iter()
            .any(|m| m.contains("00912") || m.contains("size")),
        "expected the size-00912 error, got {msgs:?}"
    );
    assert!(device.validation_messages().is_empty());
}
