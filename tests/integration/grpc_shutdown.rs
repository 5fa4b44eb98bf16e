//! Graceful shutdown (docs/design.md §5): an open `StreamActions` stream ends cleanly (status OK) when the
//! server stops, instead of holding shutdown open or failing the robot's stream.
use crate::common;

use causalnav::proto::ActionRequest;
use common::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

#[tokio::test]
async fn open_streams_end_cleanly_at_shutdown() {
    let app = TestApp::start().await;
    let mut client = app.planner().await;
    let (_tx, rx) = mpsc::channel::<ActionRequest>(1);
    let mut replies = client
        .stream_actions(with_token(ReceiverStream::new(rx), ROBOT))
        .await
        .expect("stream opens")
        .into_inner();
    let stopping = tokio::spawn(app.finish());
    // The stream finishes with OK and no message; the sender is still open, so only the server
    // can have ended it.
    let end = replies.message().await;
    assert!(matches!(end, Ok(None)), "{end:?}");
    stopping.await.expect("shutdown task");
}
