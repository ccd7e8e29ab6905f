//! The accumulators' one declaration ([`accumulators!`](crate::accumulators)): from a list of
//! the scalar fields, the episode kinds and the day's fields, the struct `Acc`, its flat form in
//! declaration order (`to_array`, `from_array`: the CPU engine's rows, the GPU's buffer), the
//! names (`ACC_NAMES`) and the episode kinds (`EPISODE_KINDS`).

/// Declares `Acc<T>` and what follows from its fields (see the module's first line).
#[macro_export]
macro_rules! accumulators {
    (
        $(#[$m:meta])*
        scalars { $( $(#[$sm:meta])* $s:ident ),+ $(,)? }
        $(#[$em:meta])*
        episodes $ep:ident { $( $i:literal : $kind:literal ($threshold:expr, $below:expr) ),+ $(,)? }
        days { $( $(#[$dm:meta])* $d:ident ),+ $(,)? }
    ) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, Default, PartialEq)]
        pub struct Acc<T> {
            $( $(#[$sm])* pub $s: T, )+
            /// The consensus episodes, in [`EPISODE_KINDS`] order.
            pub $ep: [Episode<T>; EPISODES],
            $( $(#[$dm])* pub $d: T, )+
        }

        /// The scalar fields of [`Acc`] before its episodes.
        pub const ACC_SCALARS: usize = [$(stringify!($s)),+].len();
        /// The kinds of episode tracked.
        pub const EPISODES: usize = [$($kind),+].len();
        /// The fields of the metrics over days, after the episodes.
        pub const DAY_FIELDS: usize = [$(stringify!($d)),+].len();
        /// Number of fields of [`Acc`], in declaration order (the engine stores them in that order).
        pub const ACC_FIELDS: usize = ACC_SCALARS + EPISODES * EPISODE_FIELDS + DAY_FIELDS;

        $(#[$em])*
        pub const EPISODE_KINDS: [(&str, f64, bool); EPISODES] = [$( ($kind, $threshold, $below) ),+];

        /// The fields of [`Acc`] in declaration order, each episode's as `<kind>_<field>`: the
        /// order of [`Acc::to_array`] and of the GPU's accumulator buffer.
        pub const ACC_NAMES: [&str; ACC_FIELDS] = [
            $(stringify!($s),)+
            $( concat!($kind, "_state"), concat!($kind, "_count"), concat!($kind, "_inside"), )+
            $(stringify!($d),)+
        ];

        impl<T: Copy> Acc<T> {
            /// The accumulators in [`ACC_NAMES`] order.
            #[inline(always)]
            pub fn to_array(&self) -> [T; ACC_FIELDS] {
                // written out (constant places, no index arithmetic), so the engine's per-lane
                // loads and stores stay register moves in its vectorized loop
                [
                    $(self.$s,)+
                    $( self.$ep[$i].state, self.$ep[$i].count, self.$ep[$i].inside, )+
                    $(self.$d,)+
                ]
            }

            /// The inverse of [`Acc::to_array`].
            #[inline(always)]
            pub fn from_array(v: [T; ACC_FIELDS]) -> Self {
                let mut at = 0usize;
                let mut next = || {
                    at += 1;
                    v[at - 1]
                };
                // fields are initialized in the order written: the order of `to_array`
                Acc {
                    $($s: next(),)+
                    $ep: [$( { let _ = $i; Episode { state: next(), count: next(), inside: next() } } ),+],
                    $($d: next(),)+
                }
            }
        }
    };
}
