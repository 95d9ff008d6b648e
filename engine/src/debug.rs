//! The validation layer's messenger: counts and keeps every message so that
//! tests can fail on any VALIDATION-type error or warning, with its text.
//! Loader GENERAL messages and performance hints are logged only.

use ash::vk;
use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// How many messages of each kind the messenger has received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MessageCounts {
    /// VALIDATION-type errors and warnings (these fail tests).
    pub validation: u64,
    /// Other warnings and errors (loader GENERAL, PERFORMANCE): logged only.
    pub other_warnings: u64,
    /// Informational messages: logged at debug level.
    pub info: u64,
}

/// Messages received from the validation layer.
#[derive(Debug, Default)]
pub struct MessageLog {
    inner: Mutex<Vec<String>>,
    validation: AtomicU64,
    other_warnings: AtomicU64,
    info: AtomicU64,
}

impl MessageLog {
    /// Counts of every message received since the device was created.
    pub fn counts(&self) -> MessageCounts {
        MessageCounts {
            validation: self.validation.load(Ordering::Relaxed),
            other_warnings: self.other_warnings.load(Ordering::Relaxed),
            info: self.info.load(Ordering::Relaxed),
        }
    }

    /// VALIDATION-type errors and warnings received so far.
    pub fn validation_messages(&self) -> Vec<String> {
        self.inner.lock().map(|v| v.clone()).unwrap_or_default()
    }

    /// Removes and returns the VALIDATION-type errors and warnings so far.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.inner
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
    }

    fn push(&self, msg: String) {
        if let Ok(mut v) = self.inner.lock() {
            v.push(msg);
        }
    }
}

/// The messenger callback; `user` points at the device's [`MessageLog`].
/// The layer's performance hint for copies in `GENERAL` layout. The brick
/// atlas and the ray state stay in `GENERAL` on purpose: slots are copied
/// while other slots are sampled, and a layout is per image, not per slot.
/// Counted, logged at debug level.
const GENERAL_LAYOUT_HINT: &str = "UNASSIGNED-CoreValidation-DrawState-InvalidImageLayout";

pub(crate) unsafe extern "system" fn callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: the layer passes valid callback data for the call's duration;
    // `user` is the address of the `MessageLog` that the device keeps alive
    // (in an `Arc`) until after the messenger is destroyed.
    let (text, log) = unsafe {
        let text = data
            .as_ref()
            .and_then(|d| d.message_as_c_str())
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        (text, (user as *const MessageLog).as_ref())
    };
    let serious = severity.intersects(
        vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
            | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING,
    );
    if types.contains(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION) && serious {
        log::error!("vulkan validation: {text}");
        if let Some(log) = log {
            log.validation.fetch_add(1, Ordering::Relaxed);
            log.push(text);
        }
    } else if serious && !text.contains(GENERAL_LAYOUT_HINT) {
        log::warn!("vulkan: {text}");
        if let Some(log) = log {
            log.other_warnings.fetch_add(1, Ordering::Relaxed);
        }
    } else if serious {
        log::debug!("vulkan: {text}");
        if let Some(log) = log {
            log.other_warnings.fetch_add(1, Ordering::Relaxed);
        }
    } else {
        log::debug!("vulkan: {text}");
        if let Some(log) = log {
            log.info.fetch_add(1, Ordering::Relaxed);
        }
    }
    vk::FALSE
}
