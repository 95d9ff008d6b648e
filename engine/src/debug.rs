//! The validation layer's messenger: counts and keeps every message so that
//! tests can fail on any VALIDATION-type error or warning, with its text.
//! Loader GENERAL messages and performance hints are logged only.

use ash::vk;
use std::ffi::c_void;
use std::sync::Mutex;

/// Messages received from the validation layer.
#[derive(Debug, Default)]
pub struct MessageLog {
    inner: Mutex<Vec<String>>,
}

impl MessageLog {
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
            log.push(text);
        }
    } else if serious {
        log::warn!("vulkan: {text}");
    } else {
        log::debug!("vulkan: {text}");
    }
    vk::FALSE
}
