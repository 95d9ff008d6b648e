//! Which queues a device opens beside its compute queue: the option that
//! asks for an upload queue ([`UploadQueue`]) and the rule that finds a
//! transfer-only family for it. The device opens the queue; what is
//! submitted to it, and how, is the upload lane's business (`lane`).

use ash::vk;

/// Where brick uploads are submitted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum UploadQueue {
    /// A transfer-only queue where the device has one, else inline.
    #[default]
    Auto,
    /// In the compute queue's own submissions, before each pass.
    Inline,
    /// On the upload lane: the transfer-only queue where there is one,
    /// else the compute queue with the lane's own timeline.
    Separate,
}

impl std::str::FromStr for UploadQueue {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "inline" => Ok(Self::Inline),
            "separate" => Ok(Self::Separate),
            other => Err(format!(
                "upload queue must be auto, inline or separate, not {other:?}"
            )),
        }
    }
}

/// The queue a device opened for uploads.
#[derive(Clone, Copy, Debug)]
pub(crate) struct UploadQueueInfo {
    pub queue: vk::Queue,
    pub family: u32,
    /// A queue of its own family (else the compute queue itself).
    pub dedicated: bool,
    /// The family's image copy granularity (texels; (1,1,1) on the compute
    /// queue).
    pub granularity: [u32; 3],
}

/// The transfer-only family of `families`, if any: transfer without
/// graphics or compute.
pub(crate) fn transfer_only_family(families: &[vk::QueueFamilyProperties]) -> Option<u32> {
    families
        .iter()
        .position(|f| {
            f.queue_count > 0
                && f.queue_flags.contains(vk::QueueFlags::TRANSFER)
                && !f
                    .queue_flags
                    .intersects(vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE)
        })
        .map(|i| i as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn family(flags: vk::QueueFlags, count: u32) -> vk::QueueFamilyProperties {
        vk::QueueFamilyProperties {
            queue_flags: flags,
            queue_count: count,
            ..Default::default()
        }
    }

    #[test]
    fn the_transfer_only_family_is_found_and_compute_families_are_not_taken_for_it() {
        let gc = vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE | vk::QueueFlags::TRANSFER;
        let c = vk::QueueFlags::COMPUTE | vk::QueueFlags::TRANSFER;
        let t = vk::QueueFlags::TRANSFER | vk::QueueFlags::SPARSE_BINDING;
        // lavapipe: one family that does everything.
        assert_eq!(transfer_only_family(&[family(gc, 1)]), None);
        // A discrete GPU: graphics+compute, async compute, copy engines.
        assert_eq!(
            transfer_only_family(&[family(gc, 16), family(c, 8), family(t, 2)]),
            Some(2)
        );
        // A family without queues is not one.
        assert_eq!(transfer_only_family(&[family(gc, 1), family(t, 0)]), None);
    }

    #[test]
    fn upload_queue_names_parse() {
        assert_eq!("auto".parse(), Ok(UploadQueue::Auto));
        assert_eq!("inline".parse(), Ok(UploadQueue::Inline));
        assert_eq!("separate".parse(), Ok(UploadQueue::Separate));
        assert!("transfer".parse::<UploadQueue>().is_err());
    }
}
