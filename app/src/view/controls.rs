//! The viewer's keys and the render settings they change, free of any
//! window (tests press keys by name). Every knob `flexblock render` has a
//! flag for and that can change between frames has a key here; changing the
//! gradient mode rebuilds the renderer (its pool holds gradients or not).

use flexblock_engine::Gradient;
use flexblock_raytrace::Filter;

/// The keys, for `--help`, the `h` key and the README.
pub const HELP: &str = "\
mouse: left drag orbit, right (or shift+left) drag pan, wheel zoom
keys:  0 the --tf transfer function, 1-4 presets default/ramp/opaque/transparent
       [ ] halve / double the step      e  early termination on/off
       s  shading on/off                f  filter exact/hardware
       g  gradients auto/exact/filtered/precomputed
       t  ray cast / ray trace          p  screenshot to EXR
       r  reset the camera              h  this help      q, Escape  quit";

/// Which transfer function is shown.
#[derive(Clone, Debug, PartialEq)]
pub enum TfChoice {
    /// The one `--tf` named.
    Given,
    Preset(&'static str),
    /// Edited in the panel (saved with the script's `tf-save:`).
    Edited(Box<flexblock_raytrace::TransferFunction>),
}

/// The settings keys change, in `render`'s terms.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewSettings {
    pub tf: TfChoice,
    /// Step in voxels of the smallest spacing (as `--step`).
    pub step_voxels: f32,
    /// Early-termination threshold in use (1 disables).
    pub ert: f32,
    /// The threshold `e` switches back on.
    pub ert_on: f32,
    pub shading: bool,
    pub filter: Filter,
    pub gradient: Gradient,
    /// What of the volume is kept, in voxel coordinates of full
    /// resolution (as `--clip-box`, `--clip-plane`).
    pub clip: ClipVoxels,
}

/// A clip as `render` takes it: a box per axis `[lo, hi]` and a plane
/// `n·u ≤ d`, both in voxel coordinates of full resolution.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClipVoxels {
    pub keep_box: Option<[[f32; 2]; 3]>,
    pub plane: Option<[f32; 4]>,
}

/// What a key does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    Tf(Option<&'static str>),
    Finer,
    Coarser,
    ToggleErt,
    ToggleShading,
    ToggleFilter,
    NextGradient,
    ToggleRayTrace,
    Screenshot,
    ResetCamera,
    Help,
    Quit,
}

/// What the window must do after an action.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Effect {
    /// Draw again with the new settings.
    Redraw,
    /// Rebuild the renderer, then draw again.
    Rebuild,
    /// Switch between ray casting and ray tracing.
    ToggleMode,
    Screenshot,
    ResetCamera,
    Help,
    Quit,
    /// Not possible here; the message says why.
    Refused(String),
}

/// Smallest and largest step the keys reach, in voxels.
pub const STEP_RANGE: (f32, f32) = (1.0 / 64.0, 16.0);

/// The action of a key: a character (`"s"`, `"["`) or a named key
/// (`"Escape"`). Letters are case-insensitive.
pub fn action_for(key: &str) -> Option<Action> {
    let k = key.to_lowercase();
    Some(match k.as_str() {
        "0" => Action::Tf(None),
        "1" => Action::Tf(Some("default")),
        "2" => Action::Tf(Some("ramp")),
        "3" => Action::Tf(Some("opaque")),
        "4" => Action::Tf(Some("transparent")),
        "[" => Action::Finer,
        "]" => Action::Coarser,
        "e" => Action::ToggleErt,
        "s" => Action::ToggleShading,
        "f" => Action::ToggleFilter,
        "g" => Action::NextGradient,
        "t" => Action::ToggleRayTrace,
        "p" => Action::Screenshot,
        "r" => Action::ResetCamera,
        "h" | "?" => Action::Help,
        "q" | "escape" => Action::Quit,
        _ => return None,
    })
}

impl ViewSettings {
    /// Applies `a`; returns what the window must do.
    pub fn apply(&mut self, a: Action) -> Effect {
        match a {
            Action::Tf(choice) => {
                let next = choice.map_or(TfChoice::Given, TfChoice::Preset);
                if next == self.tf {
                    return Effect::Refused("that transfer function is already shown".into());
                }
                self.tf = next;
            }
            Action::Finer | Action::Coarser => {
                let f = if a == Action::Finer { 0.5 } else { 2.0 };
                let s = self.step_voxels * f;
                if !(STEP_RANGE.0..=STEP_RANGE.1).contains(&s) {
                    return Effect::Refused(format!(
                        "step {s} voxels is outside {}..{}",
                        STEP_RANGE.0, STEP_RANGE.1
                    ));
                }
                self.step_voxels = s;
            }
            Action::ToggleErt => {
                self.ert = if self.ert < 1.0 {
                    1.0
                } else if self.ert_on < 1.0 {
                    self.ert_on
                } else {
                    0.99
                };
            }
            Action::ToggleShading => self.shading = !self.shading,
            Action::ToggleFilter => {
                self.filter = match self.filter {
                    Filter::Exact => Filter::Hardware,
                    Filter::Hardware => Filter::Exact,
                };
            }
            Action::NextGradient => {
                self.gradient = match self.gradient {
                    Gradient::Auto => Gradient::Exact,
                    Gradient::Exact => Gradient::Filtered,
                    Gradient::Filtered => Gradient::Precomputed,
                    Gradient::Precomputed => Gradient::Auto,
                };
                return Effect::Rebuild;
            }
            Action::ToggleRayTrace => return Effect::ToggleMode,
            Action::Screenshot => return Effect::Screenshot,
            Action::ResetCamera => return Effect::ResetCamera,
            Action::Help => return Effect::Help,
            Action::Quit => return Effect::Quit,
        }
        Effect::Redraw
    }

    /// A one-line summary for the window title.
    pub fn describe(&self) -> String {
        let tf = match &self.tf {
            TfChoice::Given => "--tf",
            TfChoice::Preset(p) => p,
            TfChoice::Edited(_) => "edited",
        };
        let clip = match (self.clip.keep_box.is_some(), self.clip.plane.is_some()) {
            (false, false) => "",
            (true, false) => ", clip box",
            (false, true) => ", clip plane",
            (true, true) => ", clip box + plane",
        };
        format!(
            "tf {tf}, step {} vx, ert {}, {}, {:?} filter, {:?} gradients{clip}",
            self.step_voxels,
            if self.ert < 1.0 {
                format!("{}", self.ert)
            } else {
                "off".into()
            },
            if self.shading { "shaded" } else { "unshaded" },
            self.filter,
            self.gradient
        )
        .to_lowercase()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> ViewSettings {
        ViewSettings {
            tf: TfChoice::Given,
            step_voxels: 0.5,
            ert: 0.99,
            ert_on: 0.99,
            shading: false,
            filter: Filter::Exact,
            gradient: Gradient::Auto,
            clip: ClipVoxels::default(),
        }
    }

    fn press(s: &mut ViewSettings, key: &str) -> Effect {
        s.apply(action_for(key).expect("bound key"))
    }

    #[test]
    fn every_key_in_the_help_is_bound() {
        for k in [
            "0", "1", "2", "3", "4", "[", "]", "e", "s", "f", "g", "t", "p", "r", "h", "q",
            "Escape",
        ] {
            assert!(action_for(k).is_some(), "{k}");
            let mut tokens: Vec<&str> = HELP.split([' ', ',', '\n']).collect();
            if tokens.contains(&"1-4") {
                tokens.extend(["1", "2", "3", "4"]);
            }
            assert!(tokens.contains(&k), "{k} is a word of the help");
        }
        assert_eq!(action_for("S"), Some(Action::ToggleShading));
        assert_eq!(action_for("x"), None);
    }

    #[test]
    fn keys_change_the_settings_and_toggle_back() {
        let mut s = settings();
        assert_eq!(press(&mut s, "s"), Effect::Redraw);
        assert!(s.shading);
        press(&mut s, "s");
        assert!(!s.shading);
        press(&mut s, "e");
        assert_eq!(s.ert, 1.0);
        press(&mut s, "e");
        assert_eq!(s.ert, 0.99);
        press(&mut s, "f");
        assert_eq!(s.filter, Filter::Hardware);
        press(&mut s, "[");
        assert_eq!(s.step_voxels, 0.25);
        press(&mut s, "]");
        press(&mut s, "]");
        assert_eq!(s.step_voxels, 1.0);
        assert_eq!(press(&mut s, "2"), Effect::Redraw);
        assert_eq!(s.tf, TfChoice::Preset("ramp"));
        assert!(matches!(press(&mut s, "2"), Effect::Refused(_)));
        press(&mut s, "0");
        assert_eq!(s.tf, TfChoice::Given);
    }

    #[test]
    fn gradients_cycle_through_a_rebuild_and_steps_stay_in_range() {
        let mut s = settings();
        let mut seen = vec![s.gradient];
        for _ in 0..4 {
            assert_eq!(press(&mut s, "g"), Effect::Rebuild);
            seen.push(s.gradient);
        }
        assert_eq!(seen.first(), seen.last());
        assert_eq!(seen.len(), 5);
        let mut s = settings();
        while press(&mut s, "[") == Effect::Redraw {}
        assert!(s.step_voxels >= STEP_RANGE.0);
        while press(&mut s, "]") == Effect::Redraw {}
        assert!(s.step_voxels <= STEP_RANGE.1);
    }

    #[test]
    fn ert_off_on_the_command_line_switches_on_at_the_default() {
        let mut s = settings();
        s.ert = 1.0;
        s.ert_on = 1.0;
        press(&mut s, "e");
        assert_eq!(s.ert, 0.99);
    }
}
