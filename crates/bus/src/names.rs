//! One table per named enum: each variant with the name it is written as in recordings, config,
//! scenarios and pages.
//!
//! [`named_enum!`] defines a fieldless enum from a list of `Variant = "name"` pairs. The same
//! literal becomes the variant's serde name, its [`name`](crate::Source::name), and a row of its
//! `ALL`, so the three cannot drift apart; the `match` in `name` is exhaustive, so no variant can be
//! left out of the list.

/// Defines a fieldless enum whose serde names, `ALL`, `name()` and `from_name()` come from one list.
///
/// It also reads from a `String` with an error that names what was given and every name expected:
/// a config setting adds `#[serde(try_from = "String")]` to get that error instead of serde's.
#[macro_export]
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $enum:ident {
            $( $(#[$variant_meta:meta])* $variant:ident = $name:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis enum $enum {
            $( $(#[$variant_meta])* #[serde(rename = $name)] $variant ),+
        }

        impl $enum {
            /// Every variant, in declaration order.
            pub const ALL: [$enum; [$($name),+].len()] = [$($enum::$variant),+];

            /// The name it is written as (its serde name).
            pub fn name(self) -> &'static str {
                match self {
                    $( $enum::$variant => $name ),+
                }
            }

            /// Parses a name as [`Self::name`] writes it, in any case.
            pub fn from_name(name: &str) -> Option<$enum> {
                Self::ALL.into_iter().find(|variant| variant.name().eq_ignore_ascii_case(name))
            }
        }

        impl ::std::convert::TryFrom<String> for $enum {
            type Error = String;

            fn try_from(text: String) -> Result<$enum, String> {
                $enum::from_name(&text).ok_or_else(|| {
                    format!("{text:?}: expected one of {}", $enum::ALL.map($enum::name).join(", "))
                })
            }
        }

        impl ::std::fmt::Display for $enum {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

/// Checks every variant of a named enum: its serde name is its name, and the name parses back.
#[cfg(test)]
pub(crate) fn assert_names_round_trip<T>(
    all: &[T],
    name: impl Fn(&T) -> &'static str,
    parse: impl Fn(&str) -> Option<T>,
) where
    T: serde::Serialize + PartialEq + std::fmt::Debug,
{
    for variant in all {
        let serialised = serde_json::to_value(variant).expect("a named variant serialises");
        assert_eq!(serialised, name(variant), "{variant:?}");
        assert_eq!(parse(name(variant)).as_ref(), Some(variant), "{variant:?}");
        assert_eq!(parse(&name(variant).to_ascii_uppercase()).as_ref(), Some(variant), "{variant:?} in capitals");
    }
    assert_eq!(parse("no such name"), None);
}
