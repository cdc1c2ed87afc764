//! Why a topic could not be opened, classified from iceoryx2's error enums (not from their
//! text), so that a tool can say what went wrong and the kit retries only what is transient.

use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

/// What kind of failure it is, as far as a user can act on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenFailure {
    /// The topic does not exist under this prefix: nothing publishes it (is the stack up?).
    NotFound,
    /// It exists with another type, layout or settings: a process of another build.
    Incompatible,
    /// It has no room for another port or node.
    Full,
    /// This user may not open it.
    Permission,
    /// A concurrent creation or cleanup; retried a few times before it is reported.
    Transient,
    /// Anything else.
    Other,
}

/// A topic that could not be opened: which, what kind of failure, iceoryx2's own words.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicOpenError {
    /// The topic.
    pub topic: &'static str,
    /// What was being opened ("service", "subscriber", …).
    pub part: &'static str,
    /// The kind of failure.
    pub failure: OpenFailure,
    /// iceoryx2's error.
    pub detail: String,
}

impl std::fmt::Display for TopicOpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = match self.failure {
            OpenFailure::NotFound => "it does not exist under this prefix (is the stack running?)",
            OpenFailure::Incompatible => {
                "it exists with another type or settings (a process of another reckon build?)"
            }
            OpenFailure::Full => "it has no room for another port or node (too many watchers?)",
            OpenFailure::Permission => {
                "this user may not open it (the stack runs as another user?)"
            }
            OpenFailure::Transient => "it was being created or cleaned up; retrying did not help",
            OpenFailure::Other => "iceoryx2 refused",
        };
        write!(
            f,
            "topic {} ({}): {what} [{}]",
            self.topic, self.part, self.detail
        )
    }
}

impl std::error::Error for TopicOpenError {}

/// The class of an iceoryx2 error.
pub trait Classify: std::fmt::Debug {
    /// Its [`OpenFailure`].
    fn class(&self) -> OpenFailure;
}

impl Classify for PublishSubscribeOpenError {
    fn class(&self) -> OpenFailure {
        use PublishSubscribeOpenError as E;
        match self {
            E::DoesNotExist => OpenFailure::NotFound,
            E::IncompatibleTypes
            | E::IncompatibleMessagingPattern
            | E::IncompatibleAttributes
            | E::DoesNotSupportRequestedMinBufferSize
            | E::DoesNotSupportRequestedMinHistorySize
            | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | E::DoesNotSupportRequestedAmountOfPublishers
            | E::DoesNotSupportRequestedAmountOfSubscribers
            | E::DoesNotSupportRequestedAmountOfNodes
            | E::IncompatibleOverflowBehavior => OpenFailure::Incompatible,
            E::ExceedsMaxNumberOfNodes => OpenFailure::Full,
            E::InsufficientPermissions => OpenFailure::Permission,
            E::ServiceInCorruptedState
            | E::HangsInCreation
            | E::IsMarkedForDestruction
            | E::InternalFailure
            | E::Interrupt => OpenFailure::Transient,
            #[allow(unreachable_patterns)]
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for PublishSubscribeCreateError {
    fn class(&self) -> OpenFailure {
        use PublishSubscribeCreateError as E;
        match self {
            E::AlreadyExists
            | E::IsBeingCreatedByAnotherInstance
            | E::ServiceInCorruptedState
            | E::HangsInCreation
            | E::InternalFailure
            | E::Interrupt => OpenFailure::Transient,
            E::InsufficientPermissions => OpenFailure::Permission,
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for PublishSubscribeOpenOrCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::PublishSubscribeOpenError(error) => error.class(),
            Self::PublishSubscribeCreateError(error) => error.class(),
            _ => OpenFailure::Transient,
        }
    }
}

impl Classify for EventOpenError {
    fn class(&self) -> OpenFailure {
        use EventOpenError as E;
        match self {
            E::DoesNotExist => OpenFailure::NotFound,
            E::IncompatibleMessagingPattern
            | E::IncompatibleAttributes
            | E::IncompatibleDeadline
            | E::IncompatibleNotifierCreatedEvent
            | E::IncompatibleNotifierDroppedEvent
            | E::IncompatibleNotifierDeadEvent
            | E::DoesNotSupportRequestedAmountOfNotifiers
            | E::DoesNotSupportRequestedAmountOfListeners
            | E::DoesNotSupportRequestedMaxEventId
            | E::DoesNotSupportRequestedAmountOfNodes => OpenFailure::Incompatible,
            E::ExceedsMaxNumberOfNodes => OpenFailure::Full,
            E::InsufficientPermissions => OpenFailure::Permission,
            E::ServiceInCorruptedState
            | E::HangsInCreation
            | E::IsMarkedForDestruction
            | E::InternalFailure
            | E::Interrupt => OpenFailure::Transient,
            #[allow(unreachable_patterns)]
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for EventCreateError {
    fn class(&self) -> OpenFailure {
        use EventCreateError as E;
        match self {
            E::AlreadyExists
            | E::IsBeingCreatedByAnotherInstance
            | E::ServiceInCorruptedState
            | E::InternalFailure
            | E::Interrupt => OpenFailure::Transient,
            E::InsufficientPermissions => OpenFailure::Permission,
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for EventOpenOrCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::EventOpenError(error) => error.class(),
            Self::EventCreateError(error) => error.class(),
            _ => OpenFailure::Transient,
        }
    }
}

impl Classify for PublisherCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::ExceedsMaxSupportedPublishers => OpenFailure::Full,
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for SubscriberCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::ExceedsMaxSupportedSubscribers => OpenFailure::Full,
            Self::BufferSizeExceedsMaxSupportedBufferSizeOfService
            | Self::HistoryRequestExceedsHistorySizeOfService
            | Self::HistoryRequestExceedsBufferSizeOfSubscriber => OpenFailure::Incompatible,
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for ListenerCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::ExceedsMaxSupportedListeners => OpenFailure::Full,
            _ => OpenFailure::Other,
        }
    }
}

impl Classify for NotifierCreateError {
    fn class(&self) -> OpenFailure {
        match self {
            Self::ExceedsMaxSupportedNotifiers => OpenFailure::Full,
            _ => OpenFailure::Other,
        }
    }
}

/// The [`TopicOpenError`] in `error`'s chain, if an open of a topic is what failed.
pub fn topic_open_error(error: &anyhow::Error) -> Option<&TopicOpenError> {
    error
        .chain()
        .find_map(|cause| cause.downcast_ref::<TopicOpenError>())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iceoryx2_errors_are_classified_by_variant_and_explained() {
        assert_eq!(
            PublishSubscribeOpenError::DoesNotExist.class(),
            OpenFailure::NotFound
        );
        assert_eq!(
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes
            )
            .class(),
            OpenFailure::Incompatible
        );
        assert_eq!(
            SubscriberCreateError::ExceedsMaxSupportedSubscribers.class(),
            OpenFailure::Full
        );
        assert_eq!(
            EventOpenError::IsMarkedForDestruction.class(),
            OpenFailure::Transient
        );
        let error = anyhow::Error::from(TopicOpenError {
            topic: "odometry/fused",
            part: "service",
            failure: OpenFailure::NotFound,
            detail: "DoesNotExist".into(),
        })
        .context("echo");
        let found = topic_open_error(&error).expect("in the chain");
        assert_eq!(found.failure, OpenFailure::NotFound);
        assert!(found.to_string().contains("is the stack running?"));
    }
}
